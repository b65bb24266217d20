"""State filters of the multi-level method: undercomplete auto-encoders chained down the levels.

With m levels (k = 1 coarsest ... m finest) the filter F(. | delta_k) maps a
window from the space of level k+1 into that of level k (same dimension in and out, narrower in
the middle), and the filters chain down to the coarsest level:

    s^{p,m} = s^p,   s^{p,k} = F(s^{p,k+1} | delta_k)  for k = m-1, ..., 1.

Filter loss (the paper's J_F, level discount gamma):

    J_F = sum_{k=1}^{m-1} gamma^(k-1) * mean_batch ||s^{p,k+1} - s^{p,k}||^2

(squared Euclidean norm over the window entries, averaged over the batch).

In code, levels are 0-based (index 0 = coarsest): ``filters[j]`` maps the space of level j+1 into
that of level j, and ``filter_chain`` returns ``hats`` with ``hats[j]`` = s^{p,j+1} in the
paper's numbering, so ``hats[-1]`` is the raw window.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from mlprl.rl.mlp import mlp


class AutoEncoderFilter(nn.Module):
    """Undercomplete auto-encoder ``x -> decoder(encoder(x))`` with a linear bottleneck.

    Encoder: ``Linear -> ReLU`` per hidden width, then ``Linear`` to ``bottleneck_dim``; the decoder
    mirrors the hidden widths back to ``dim``. Every level's filter has this same structure.

    Args:
        dim: size of the window s^p (input and output).
        bottleneck_dim: width of the code, < dim (undercomplete).
        hidden_sizes: encoder hidden widths (decoder uses them reversed).
    """

    def __init__(self, dim: int, bottleneck_dim: int, hidden_sizes: Sequence[int] = (64,)) -> None:
        super().__init__()
        if dim < 2:
            raise ValueError(f"dim must be >= 2 for an undercomplete filter, got {dim}")
        if not 1 <= bottleneck_dim < dim:
            raise ValueError(
                f"bottleneck_dim must be in [1, {dim - 1}] (undercomplete), got {bottleneck_dim}"
            )
        self.dim = int(dim)
        self.bottleneck_dim = int(bottleneck_dim)
        hidden = [int(h) for h in hidden_sizes]
        self.encoder = mlp(self.dim, self.bottleneck_dim, hidden)
        self.decoder = mlp(self.bottleneck_dim, self.dim, hidden[::-1])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.encoder(x))


def filter_chain(window: torch.Tensor, filters: Sequence[nn.Module]) -> list[torch.Tensor]:
    """Filter a window of level ``len(filters)`` down to level 0.

    Returns ``hats`` of length ``len(filters) + 1``: ``hats[-1] = window`` and
    ``hats[j] = filters[j](hats[j + 1])``; ``hats[0]`` is the fully filtered window.
    """
    hats = [window]
    for f in reversed(list(filters)):
        hats.append(f(hats[-1]))
    hats.reverse()
    return hats


def filter_loss(hats: Sequence[torch.Tensor], level_gamma: float) -> torch.Tensor:
    """``J_F = sum_j gamma^j mean_batch ||hats[j+1] - hats[j]||^2`` (j = k-1, 0 = coarsest term).

    ``hats`` as returned by :func:`filter_chain` (at least two entries).
    """
    if len(hats) < 2:
        raise ValueError(f"filter_loss needs at least one filter (two windows), got {len(hats)}")
    if not 0.0 <= level_gamma <= 1.0:
        raise ValueError(f"level_gamma must be in [0, 1], got {level_gamma}")
    total = hats[0].new_zeros(())
    for j in range(len(hats) - 1):
        diff = hats[j + 1] - hats[j]
        total = total + (level_gamma**j) * diff.square().sum(-1).mean()
    return total
