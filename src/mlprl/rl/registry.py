"""The table of training methods, and the factory and loader built on it.

One entry per method name: the class and the constructor arguments that name adds. Both
:func:`make_method` and :func:`load_method` read this table, so a new method is registered here
once.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mlprl.rl.baseline_pid import PIDBaseline
from mlprl.rl.baseline_sac import SACBaseline
from mlprl.rl.checkpoint import read_manifest
from mlprl.rl.method import EnvFactory, Method
from mlprl.rl.method_config import MethodConfig
from mlprl.rl.progressive import ProgressiveSAC

METHODS: dict[str, tuple[type[Method], dict[str, Any]]] = {
    "progressive": (ProgressiveSAC, {}),
    "sac": (SACBaseline, {"multi_resolution": False}),
    "sac-mr": (SACBaseline, {"multi_resolution": True}),
    "pid": (PIDBaseline, {}),
}
"""Method name -> (class, extra constructor keyword arguments)."""

METHOD_NAMES: tuple[str, ...] = tuple(METHODS)
"""Names accepted by :func:`make_method`."""


def make_method(
    name: str, env_factories: Sequence[EnvFactory], config: MethodConfig | None = None
) -> Method:
    """Build the method ``name`` (one of :data:`METHOD_NAMES`) on a ladder of env factories.

    ``len(config.level_steps)`` must equal ``len(env_factories)`` for ``progressive`` and
    ``sac-mr``; ``sac`` and ``pid`` use the finest factory (``pid`` tunes at
    ``config.pid.tuning_level``).
    """
    config = config if config is not None else MethodConfig()
    factories = list(env_factories)
    if not factories or not all(callable(f) for f in factories):
        raise ValueError("env_factories must be a non-empty list of zero-argument callables")
    if name not in METHODS:
        raise ValueError(f"name must be one of {METHOD_NAMES}, got {name!r}")
    cls, kwargs = METHODS[name]
    return cls(factories, config, **kwargs)


def load_method(directory: str | Path, env_factories: Sequence[EnvFactory]) -> Method:
    """Load any method saved by :meth:`Method.save` (dispatches on the manifest's method name)."""
    name = read_manifest(directory).get("method")
    if name not in METHODS:
        raise ValueError(f"checkpoint {directory}: unknown method {name!r} in manifest.json")
    cls, _ = METHODS[name]
    return cls.load(directory, env_factories)
