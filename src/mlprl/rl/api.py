"""The learner's public entry point: method interface, settings, events, factory and loader.

Experiments code against this module only: build a method with :func:`make_method`, run it with
:meth:`Method.train` (resumable), evaluate with :meth:`Method.act` or
:meth:`Method.policy_variants`, checkpoint with :meth:`Method.save` / :func:`load_method`.

Nothing is defined here; the names come from the modules that own them (so that the methods
themselves, which need the interface, never import the registry that imports them):

- :mod:`mlprl.rl.method`: :class:`Method`, the events, :class:`StagePlan`, ``API_VERSION``;
- :mod:`mlprl.rl.method_config`: :class:`MethodConfig` and its parts;
- :mod:`mlprl.rl.registry`: :func:`make_method`, :func:`load_method`, ``METHOD_NAMES``.
"""

from __future__ import annotations

from mlprl.rl.method import (
    API_VERSION,
    Callback,
    CheckpointHook,
    EnvFactory,
    EpisodeEvent,
    Event,
    Method,
    StageEvent,
    StageKind,
    StagePlan,
    StepEvent,
)
from mlprl.rl.method_config import FilterConfig, MethodConfig, PIDConfig, PlateauConfig
from mlprl.rl.registry import METHOD_NAMES, load_method, make_method

__all__ = [
    "API_VERSION",
    "METHOD_NAMES",
    "Callback",
    "CheckpointHook",
    "EnvFactory",
    "EpisodeEvent",
    "Event",
    "FilterConfig",
    "Method",
    "MethodConfig",
    "PIDConfig",
    "PlateauConfig",
    "StageEvent",
    "StageKind",
    "StagePlan",
    "StepEvent",
    "load_method",
    "make_method",
]
