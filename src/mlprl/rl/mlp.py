"""The plain multilayer-perceptron builder shared by the filters and the actor's trunk."""

from __future__ import annotations

from collections.abc import Sequence

from torch import nn


def mlp(
    in_dim: int,
    out_dim: int,
    hidden_sizes: Sequence[int],
    activation: type[nn.Module] = nn.ReLU,
) -> nn.Sequential:
    """``Linear -> activation`` per hidden width, then a final ``Linear`` (no output activation)."""
    if in_dim < 1 or out_dim < 1:
        raise ValueError(f"in_dim and out_dim must be >= 1, got {in_dim} and {out_dim}")
    layers: list[nn.Module] = []
    last = in_dim
    for width in hidden_sizes:
        if width < 1:
            raise ValueError(f"hidden_sizes entries must be >= 1, got {list(hidden_sizes)}")
        layers += [nn.Linear(last, width), activation()]
        last = width
    layers.append(nn.Linear(last, out_dim))
    return nn.Sequential(*layers)
