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

Generic family (bring your own environment, docs/custom-env.md): an ``env.id`` that is not one
of the above but a registered Gymnasium id or a ``module:Class`` entry point, with
``env.level_kwargs`` (one ``gymnasium.make`` keyword dict per level, coarse to fine) and optional
``env.tasks`` (reset options per evaluation task, suite ``tasks``). The observation convention
(``Dict(proprio=1-D Box, task=1-D Box)``, a 1-D ``[-1, 1]`` Box action space, equal spaces at
every level) is checked when the ladder is planned, so a bad env fails before a run folder
exists. ``info["lattice_updates"]`` is optional (counted as 0). Evaluation uses the generic
metrics (return, length, reward per step); the Table II attitude metrics apply when every task
gives a numeric ``goal`` option and the env reports ``info["angle"]``.

Attitude families (toy, jfc) have tasks ``reset(options={"goal": radians})``; the fish family
has ``reset(options={"target": (x, y)})``. Where an environment's module is not installed yet,
:class:`EnvUnavailable` (a ``ValueError``) says so in one line instead of an ImportError.
"""

from __future__ import annotations

import contextlib
import importlib
import math
import os
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from mlprl.experiments.config import GENERIC_SUITE, ConfigError, EnvSettings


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
    """``attitude`` (goal angle, Table II metrics), ``target`` (swim to a point) or ``generic``
    (return, length, reward per step)."""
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
    generic: bool = False
    """A user environment driven by ``env.level_kwargs`` (no ladder or task modules)."""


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


def _builtin_family(env_id: str) -> Family | None:
    for fam in FAMILIES.values():
        if env_id == fam.env_id or env_id in fam.aliases:
            return fam
    return None


def family_of(env_id: str) -> Family:
    """The family of a config's ``env.id``; unknown ids raise :class:`ConfigError`.

    An id that is no built-in family but a registered Gymnasium id or a ``module:Class`` entry
    point is a generic family (its kind is refined by :func:`plan_ladder`).
    """
    fam = _builtin_family(env_id)
    if fam is not None:
        return fam
    _resolve_generic(env_id)  # raises ConfigError for an unknown id
    return Family(_slug(env_id), env_id, "generic", "", "", renders=False, generic=True)


def _slug(env_id: str) -> str:
    """Run-folder name of a generic env: the id's last component, filesystem-safe."""
    last = re.split(r"[/:]", env_id)[-1] or "custom"
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", last)[:40]


@contextlib.contextmanager
def _cwd_on_path():
    """Let ``module:Class`` name a module relative to the current directory (like uvicorn)."""
    cwd = os.getcwd()
    added = cwd not in sys.path and "" not in sys.path
    if added:
        sys.path.insert(0, cwd)
    try:
        yield
    finally:
        if added:
            with contextlib.suppress(ValueError):
                sys.path.remove(cwd)


def _resolve_generic(env_id: str) -> Any:
    """What ``gymnasium.make`` gets for a generic id: the id itself or an :class:`EnvSpec`."""
    import mlprl.envs  # noqa: F401  (registers the mlprl ids)

    if ":" in env_id:
        module_name, _, attr = env_id.partition(":")
        if not module_name or not attr:
            raise ConfigError(
                f"config field 'env.id': {env_id!r} is not a module:Class entry point"
            )
        try:
            with _cwd_on_path():
                module = importlib.import_module(module_name)
        except ImportError as exc:
            raise ConfigError(
                f"config field 'env.id': cannot import module {module_name!r} of {env_id!r} ({exc})"
            ) from None
        target = getattr(module, attr, None)
        if callable(target):
            return gym.envs.registration.EnvSpec(
                id=env_id, entry_point=target, disable_env_checker=True
            )
        if attr in gym.registry:  # gymnasium's own "module:EnvId" form
            return attr
        raise ConfigError(
            f"config field 'env.id': module {module_name!r} has no class or registered id {attr!r}"
        )
    if env_id in gym.registry:
        return env_id
    known = ", ".join(f.env_id for f in FAMILIES.values())
    raise ConfigError(
        f"config field 'env.id': unknown environment {env_id!r} (built-in: {known}; or any "
        f"registered Gymnasium id or module:Class with env.level_kwargs, see docs/custom-env.md)"
    )


def _short(obj: Any, limit: int = 160) -> str:
    text = " ".join(repr(obj).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _space_layout(space: Any, where: str) -> tuple[int, int]:
    """(proprio dim, task dim) of a conventional observation space, else :class:`ConfigError`."""
    conv = "Dict(proprio=1-D Box, task=1-D Box) (docs/custom-env.md)"
    if not isinstance(space, spaces.Dict) or set(space.spaces) != {"proprio", "task"}:
        raise ConfigError(f"{where}: observation_space must be {conv}, got {_short(space)}")
    for key in ("proprio", "task"):
        sub = space[key]
        if not isinstance(sub, spaces.Box) or len(sub.shape) != 1:
            raise ConfigError(
                f"{where}: observation_space[{key!r}] must be a 1-D Box, got {_short(sub)}"
            )
    return int(space["proprio"].shape[0]), int(space["task"].shape[0])


def _action_dim(space: Any, where: str) -> int:
    ok = (
        isinstance(space, spaces.Box)
        and len(space.shape) == 1
        and np.allclose(space.low, -1.0)
        and np.allclose(space.high, 1.0)
    )
    if not ok:
        raise ConfigError(f"{where}: action_space must be a 1-D Box in [-1, 1], got {_short(space)}")
    return int(space.shape[0])


def _make_generic(env_id: str, kwargs: dict[str, Any], make_args: dict[str, Any], where: str):
    target = _resolve_generic(env_id)
    try:
        return gym.make(target, **make_args, **kwargs)
    except (gym.error.Error, TypeError, ValueError) as exc:
        msg = " ".join(str(exc).split())
        raise ConfigError(f"{where}: gymnasium.make({env_id!r}, **{kwargs}) failed: {msg}") from None


def _check_generic(env: EnvSettings, make_kwargs: Sequence[dict[str, Any]]) -> bool:
    """Make every level once (no reset) and check the conventions; True when Table II applies.

    Attitude metrics apply when every task gives a numeric ``goal`` and the coarsest level
    reports ``info["angle"]`` after one step with the zero action.
    """
    layout = None
    attitude = env.tasks is not None and all(_goal_of(t.options) is not None for t in env.tasks)
    for i, kw in enumerate(make_kwargs):
        made = _make_generic(
            env.id, kw, {"disable_env_checker": True}, f"config field 'env.level_kwargs' (level {i})"
        )
        where = f"config field 'env.id': {env.id} (level {i}, {kw})"
        try:
            here = (_space_layout(made.observation_space, where), _action_dim(made.action_space, where))
            if layout is not None and here != layout:
                raise ConfigError(
                    f"{where}: (proprio, task) dims and action dim {here} differ from level 0's "
                    f"{layout}; every level must share the spaces"
                )
            layout = here
            if i == 0 and attitude and env.tasks:
                made.reset(seed=0, options=env.tasks[0].options)
                info = made.step(np.zeros(made.action_space.shape, dtype=np.float32))[4]
                attitude = "angle" in info
        finally:
            made.close()
    return attitude


def _goal_of(options: dict[str, Any]) -> float | None:
    goal = options.get("goal")
    if isinstance(goal, int | float) and not isinstance(goal, bool) and math.isfinite(goal):
        return float(goal)
    return None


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


def _plan_generic(env: EnvSettings, sim_device: str) -> LadderPlan:
    if sim_device != "cpu":
        raise ConfigError(
            f"config field 'devices.sim_device': a generic environment gets no device keyword; "
            f"put it in env.level_kwargs and keep sim_device cpu, got {sim_device!r}"
        )
    level_kwargs = list(env.level_kwargs or [])
    levels = tuple(range(len(level_kwargs))) if env.levels is None else tuple(env.levels)
    kwargs = tuple({**level_kwargs[lvl], **env.kwargs} for lvl in levels)
    base = family_of(env.id)
    target = _resolve_generic(env.id)
    spec = target if isinstance(target, gym.envs.registration.EnvSpec) else gym.spec(target)
    if env.max_episode_steps is None and spec.max_episode_steps is None:
        raise ConfigError(
            f"config field 'env.max_episode_steps': {env.id} has no registered episode horizon; "
            f"set one (evaluation episodes must end), e.g. max_episode_steps: 200"
        )
    kind = "attitude" if _check_generic(env, kwargs) else "generic"
    fam = Family(base.name, env.id, kind, "", "", renders=False, generic=True)
    return LadderPlan(fam, env.ladder, levels, kwargs)


def plan_ladder(env: EnvSettings, sim_device: str = "cpu") -> LadderPlan:
    """Resolve ``env.ladder``/``env.levels`` into per-level ``gymnasium.make`` arguments.

    Generic envs (``env.level_kwargs``): each level is made once here and its spaces checked.
    """
    builtin = _builtin_family(env.id)
    if env.is_generic:
        if builtin is not None:
            raise ConfigError(
                f"config field 'env.level_kwargs': {builtin.env_id} is a built-in family; choose "
                f"its levels with env.ladder and env.levels instead"
            )
        return _plan_generic(env, sim_device)
    if builtin is None:
        family_of(env.id)  # unknown id -> ConfigError naming env.id
        raise ConfigError(
            f"config field 'env.level_kwargs': {env.id!r} is not a built-in family; give one "
            f"gymnasium.make keyword dict per level, coarse to fine (docs/custom-env.md)"
        )
    fam = builtin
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
    if not plan.family.generic:
        _import(plan.family.ladders_module, plan.family)
    import mlprl.envs  # noqa: F401  (registers the ids)

    kwargs = dict(plan.make_kwargs[index])
    if render_mode is not None:
        kwargs["render_mode"] = render_mode
    make_args: dict[str, Any] = {"disable_env_checker": True}
    if env.max_episode_steps is not None:
        make_args["max_episode_steps"] = env.max_episode_steps
    if plan.family.generic:
        where = f"config field 'env.level_kwargs' (level {index})"
        return HistoryWindow(
            _make_generic(env.id, kwargs, make_args, where), length=env.history_length
        )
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


def _generic_tasks(env: EnvSettings, suite: str) -> list[Task]:
    if suite != GENERIC_SUITE:
        raise ConfigError(
            f"config field 'eval.suite': a generic environment has the suite {GENERIC_SUITE!r} "
            f"(env.tasks), got {suite!r}"
        )
    if env.tasks is None:
        return [Task("default", {})]
    out = []
    for i, spec in enumerate(env.tasks):
        goal = _goal_of(spec.options)
        if spec.label is not None:
            label = spec.label
        elif goal is not None:
            label = f"{math.degrees(goal):+.0f}°"
        else:
            label = ", ".join(f"{k}={v}" for k, v in spec.options.items()) or f"task {i}"
        out.append(Task(label, dict(spec.options), goal))
    return out


def task_suite(env: EnvSettings | str, suite: str) -> list[Task]:
    """The tasks of a named suite for an environment (its settings, or a built-in family's id).

    A generic environment's tasks live in ``env.tasks``, so it needs the settings.
    """
    if isinstance(env, EnvSettings):
        if env.is_generic:
            return _generic_tasks(env, suite)
        env = env.id
    env_id = env
    fam = family_of(env_id)
    if fam.generic:
        raise ConfigError(
            f"config field 'env.id': the tasks of the generic environment {env_id!r} are in "
            f"env.tasks; task_suite needs the env settings, not the id"
        )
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
