"""Environment registry of the experiments: a config's ``env`` section -> env factories and tasks.

One place knows, per environment family, how a named ladder maps to ``gymnasium.make`` keyword
arguments per level, which task suites exist and what a task's reset options are:

=========  ============================  ===========================  ==========================
family     id                            ladders                      suites
=========  ============================  ===========================  ==========================
``toy``    ``mlprl/ToyAttitude-v0``      ``default`` (16, 32, 64      ``jfc21`` (same 21 goals)
                                         radial cells)
``jfc``    ``mlprl/JetFlowControl-v0``   ``tiny``, ``cpu``, ``paper`` ``jfc21``
``fish``   ``mlprl/FishCruising-v0``     ``cpu``, ``paper``, ...      ``mlprl.envs.fish.tasks``
=========  ============================  ===========================  ==========================

Attitude families (toy, jfc) have tasks ``reset(options={"goal": radians})``; the fish family
has ``reset(options={"target": (x, y)})``. Where an environment's module is not installed yet,
:class:`EnvUnavailable` (a ``ValueError``) says so in one line instead of an ImportError.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym

from mlprl.experiments.config import ConfigError, EnvSettings, ExperimentConfig

EnvFactory = Callable[[], gym.Env]


class EnvUnavailable(ValueError):
    """The environment (or its ladder/task module) is not available in this installation."""


@dataclass(frozen=True)
class Task:
    """One evaluation task: a label, the reset options that set it, and its goal if it has one."""

    label: str
    """Short human label, e.g. ``"+25°"`` or ``"(1.0, 0.5)"``."""
    options: dict[str, Any]
    """Keyword options of ``env.reset(options=...)`` that select the task."""
    goal_rad: float | None = None
    """Goal angle in radians for attitude tasks, else ``None``."""


@dataclass(frozen=True)
class Family:
    """How the experiments drive one environment id."""

    name: str
    """Short family name used in run-folder names (``toy``, ``jfc``, ``fish``)."""
    env_id: str
    """Gymnasium id."""
    kind: str
    """``attitude`` (goal angle, Table II metrics) or ``target`` (swim to a point)."""
    ladders_module: str
    """Module holding the named ladders."""
    tasks_module: str
    """Module holding the task sets."""
    sim_device_kwarg: str | None = None
    """Keyword of ``gymnasium.make`` that selects the simulation device (``None`` = CPU only)."""
    renders: bool = True
    """The env supports ``render_mode="rgb_array"``."""
    aliases: tuple[str, ...] = field(default_factory=tuple)
    """Other accepted ``env.id`` spellings."""


FAMILIES: dict[str, Family] = {
    "toy": Family(
        "toy", "mlprl/ToyAttitude-v0", "attitude", "mlprl.envs.toy", "mlprl.envs.toy",
        renders=False, aliases=("toy",),
    ),
    "jfc": Family(
        "jfc", "mlprl/JetFlowControl-v0", "attitude", "mlprl.envs.jfc.ladders",
        "mlprl.envs.jfc.tasks", sim_device_kwarg="sim_device", aliases=("jfc",),
    ),
    "fish": Family(
        "fish", "mlprl/FishCruising-v0", "target", "mlprl.envs.fish.ladders",
        "mlprl.envs.fish.tasks", sim_device_kwarg="sim_device", aliases=("fish",),
    ),
}

# Ladder sizes as given in the issues; used only when a ladder module does not expose a table.
_KNOWN_LADDER_LEVELS: dict[str, dict[str, int]] = {
    "jfc": {"tiny": 2, "cpu": 3, "paper": 3},
    "fish": {"cpu": 2, "paper": 2, "cpu3": 3, "level0": 1},
}


def family_of(env_id: str) -> Family:
    """The family of a config's ``env.id``; unknown ids raise :class:`ConfigError`."""
    for fam in FAMILIES.values():
        if env_id == fam.env_id or env_id in fam.aliases:
            return fam
    known = ", ".join(f.env_id for f in FAMILIES.values())
    raise ConfigError(f"config field 'env.id': unknown environment {env_id!r} (allowed: {known})")


def _import(module: str, fam: Family) -> Any:
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name and (module == exc.name or module.startswith(exc.name + ".")):
            raise EnvUnavailable(
                f"environment {fam.env_id} is not available in this installation "
                f"(module {module} is missing); choose another env.id, e.g. mlprl/ToyAttitude-v0"
            ) from None
        raise


def _ladder_table(fam: Family) -> dict[str, int]:
    """Ladder name -> number of levels for a family."""
    if fam.name == "toy":
        toy = _import("mlprl.envs.toy", fam)
        table = {"default": len(toy.TOY_LADDER_CELLS)}
        for name, cells in getattr(toy, "TOY_LADDERS", {}).items():
            table[str(name)] = len(cells)
        return table
    mod = _import(fam.ladders_module, fam)
    for attr in ("LADDERS", "LADDER_PRESETS", "PRESETS"):
        table = getattr(mod, attr, None)
        if isinstance(table, dict) and table:
            return {str(k): len(_levels_of(v)) for k, v in table.items()}
    return dict(_KNOWN_LADDER_LEVELS.get(fam.name, {}))


def _levels_of(ladder: Any) -> Sequence[Any]:
    for attr in ("levels", "grids", "cells"):
        value = getattr(ladder, attr, None)
        if value is not None:
            return list(value)
    return list(ladder)


@dataclass(frozen=True)
class LadderPlan:
    """The resolved ladder of a run: which ladder levels are used and how each is made."""

    family: Family
    """The env family."""
    ladder: str
    """Ladder name."""
    ladder_levels: tuple[int, ...]
    """Indices into the named ladder of the levels used, coarse to fine."""
    make_kwargs: tuple[dict[str, Any], ...]
    """``gymnasium.make`` keyword arguments per level used."""


def plan_ladder(env: EnvSettings, sim_device: str = "cpu") -> LadderPlan:
    """Resolve ``env.ladder``/``env.levels`` into per-level ``gymnasium.make`` arguments."""
    fam = family_of(env.id)
    table = _ladder_table(fam)
    if env.ladder not in table:
        raise ConfigError(
            f"config field 'env.ladder': unknown ladder {env.ladder!r} for {fam.env_id} "
            f"(allowed: {', '.join(sorted(table))})"
        )
    n = table[env.ladder]
    levels = tuple(range(n)) if env.levels is None else tuple(env.levels)
    if max(levels) >= n:
        raise ConfigError(
            f"config field 'env.levels': ladder {env.ladder!r} has levels 0..{n - 1}, got {list(levels)}"
        )
    if sim_device != "cpu" and fam.sim_device_kwarg is None:
        raise ConfigError(
            f"config field 'devices.sim_device': {fam.env_id} simulates on the CPU only, got {sim_device!r}"
        )
    kwargs = []
    for lvl in levels:
        kw: dict[str, Any] = {"level": lvl}
        if fam.name != "toy" or env.ladder != "default":
            kw["ladder"] = env.ladder if fam.name != "toy" else _toy_cells(env.ladder)
        if fam.sim_device_kwarg is not None:
            kw[fam.sim_device_kwarg] = sim_device
        kw.update(env.kwargs)
        kwargs.append(kw)
    return LadderPlan(fam, env.ladder, levels, tuple(kwargs))


def _toy_cells(name: str) -> tuple[int, ...]:
    toy = importlib.import_module("mlprl.envs.toy")
    return tuple(getattr(toy, "TOY_LADDERS", {}).get(name, toy.TOY_LADDER_CELLS))


def make_env(
    plan: LadderPlan, index: int, env: EnvSettings, render_mode: str | None = None
) -> gym.Env:
    """One env at level ``index`` of the plan (0 = coarsest used), windowed and time-limited."""
    from mlprl.envs.wrappers import HistoryWindow

    if not 0 <= index < len(plan.make_kwargs):
        raise ValueError(f"index must be in [0, {len(plan.make_kwargs) - 1}], got {index}")
    _import(plan.family.ladders_module, plan.family)
    import mlprl.envs  # noqa: F401  (registers the ids)

    kwargs = dict(plan.make_kwargs[index])
    if render_mode is not None:
        kwargs["render_mode"] = render_mode
    make_args: dict[str, Any] = {"disable_env_checker": True}
    if env.max_episode_steps is not None:
        make_args["max_episode_steps"] = env.max_episode_steps
    try:
        inner = gym.make(plan.family.env_id, **make_args, **kwargs)
    except ModuleNotFoundError as exc:
        raise EnvUnavailable(
            f"environment {plan.family.env_id} is not available in this installation "
            f"({exc}); choose another env.id, e.g. mlprl/ToyAttitude-v0"
        ) from None
    except (gym.error.Error, TypeError) as exc:
        raise EnvUnavailable(f"cannot make {plan.family.env_id} with {kwargs}: {exc}") from None
    return HistoryWindow(inner, length=env.history_length)


def make_factories(
    config: ExperimentConfig, wrap: Callable[[gym.Env, int], gym.Env] | None = None
) -> list[EnvFactory]:
    """Zero-argument env factories, coarse to fine, for the levels the config uses.

    ``wrap(env, index)`` (optional) wraps each made env, e.g. with a cost meter.
    """
    plan = plan_ladder(config.env, config.devices.sim_device)

    def factory(i: int) -> EnvFactory:
        def make() -> gym.Env:
            env = make_env(plan, i, config.env)
            return wrap(env, i) if wrap is not None else env

        return make

    return [factory(i) for i in range(len(plan.make_kwargs))]


def resolve_level(level: str | int, n_levels: int, where: str = "level") -> int:
    """``finest``/``coarsest``/an index (negative counts from the finest) -> index in [0, n)."""
    if level == "finest":
        return n_levels - 1
    if level == "coarsest":
        return 0
    try:
        idx = int(level)
    except (TypeError, ValueError):
        raise ValueError(f"{where} must be finest, coarsest or an integer, got {level!r}") from None
    if idx < 0:
        idx += n_levels
    if not 0 <= idx < n_levels:
        raise ValueError(f"{where} must be in [0, {n_levels - 1}] (levels used), got {level!r}")
    return idx


def task_suite(env_id: str, suite: str) -> list[Task]:
    """The tasks of a named suite for an environment id."""
    fam = family_of(env_id)
    if fam.kind == "attitude":
        if fam.name == "toy":
            toy = _import("mlprl.envs.toy", fam)
            sets = {"jfc21": toy.TOY_TASK_GOALS_RAD, **getattr(toy, "TASK_SETS", {})}
        else:
            sets = dict(_import(fam.tasks_module, fam).TASK_SETS)
        if suite not in sets:
            raise ConfigError(
                f"config field 'eval.suite': unknown suite {suite!r} for {fam.env_id} "
                f"(allowed: {', '.join(sorted(sets))})"
            )
        return [
            Task(f"{math.degrees(g):+.0f}°", {"goal": float(g)}, float(g)) for g in sets[suite]
        ]
    sets = dict(_import(fam.tasks_module, fam).TASK_SETS)
    if suite not in sets:
        raise ConfigError(
            f"config field 'eval.suite': unknown suite {suite!r} for {fam.env_id} "
            f"(allowed: {', '.join(sorted(sets))})"
        )
    tasks = []
    for target in sets[suite]:
        xy = tuple(float(v) for v in target)
        tasks.append(Task(f"({xy[0]:.2f}, {xy[1]:.2f})", {"target": xy}))
    return tasks


def default_suite(env_id: str) -> str:
    """The suite used when a config names none that fits (first suite of the family)."""
    fam = family_of(env_id)
    if fam.kind == "attitude":
        return "jfc21"
    sets = _import(fam.tasks_module, fam).TASK_SETS
    return next(iter(sets))
