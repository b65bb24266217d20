"""Translation of an :class:`ExperimentConfig` into the learner's :class:`mlprl.rl.api.MethodConfig`.

The experiment config speaks in per-stage seconds (``schedule.level_seconds``,
``filter_seconds``, ``sac_seconds``); the method API takes a total wall budget and a share per
stage of its plan (``wall_budget_s``, ``stage_wall_fractions``). :func:`method_config` builds the
method's step-only config, reads the method's stage plan, and turns the seconds of each planned
stage into those two numbers, so that both describe the same budgets.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from mlprl.experiments.config import ConfigError, ExperimentConfig
from mlprl.experiments.envs import resolve_level


def _base_config(cfg: ExperimentConfig, n_levels: int):
    from mlprl.rl.api import FilterConfig, MethodConfig, PIDConfig, PlateauConfig
    from mlprl.rl.config import SACConfig
    from mlprl.rl.rollout import RolloutConfig

    # The run config's sac section is the learner's schema (mlprl.rl.config.SACHyperParameters);
    # the learner-only device and seed come from the devices section and the run's seed.
    sac = SACConfig(**cfg.sac.model_dump(), device=cfg.devices.learner_device, seed=cfg.seed)
    filt = FilterConfig(**cfg.filter.model_dump())
    p = cfg.progressive.plateau
    plateau = PlateauConfig(**p.model_dump(exclude={"enabled"})) if p.enabled else None
    try:
        tuning_level = resolve_level(cfg.pid.tuning_level, n_levels, "pid.tuning_level")
    except ValueError as exc:
        raise ConfigError(f"config field 'pid.tuning_level': {exc}") from None
    pid = PIDConfig(
        tuning_goals_rad=tuple(math.radians(g) for g in cfg.pid.tuning_goals_deg),
        search_evaluations=cfg.pid.search_evaluations,
        tuning_level=tuning_level,
        direction_band=cfg.pid.direction_band,
        gains=None if cfg.pid.gains is None else tuple(cfg.pid.gains),
    )
    level_steps = tuple(cfg.schedule.level_steps)
    if cfg.method in ("progressive", "sac-mr") and len(level_steps) != n_levels:
        raise ConfigError(
            f"config field 'schedule.level_steps': {cfg.method} needs one entry per level used "
            f"({n_levels} levels), got {len(level_steps)}"
        )
    return MethodConfig(
        sac=sac,
        level_steps=level_steps,
        filter_steps=cfg.schedule.filter_steps,
        sac_steps=cfg.schedule.sac_steps,
        wall_budget_s=cfg.schedule.wall_budget_s,
        filter=filt,
        **cfg.progressive.method_fields(),
        plateau=plateau,
        pid=pid,
        rollout=RolloutConfig(
            mode=cfg.devices.rollout,
            workers=cfg.devices.workers,
            ray_address=cfg.devices.ray_address,
            ray_max_restarts=cfg.devices.ray_max_restarts,
            sim_threads=cfg.devices.sim_threads,
            learner_threads=cfg.devices.learner_threads,
            pin_threads=cfg.devices.pin_threads,
            worker_timeout_s=cfg.devices.worker_timeout_s,
        ),
        seed=cfg.seed,
    )


def stage_seconds(cfg: ExperimentConfig, plan: Sequence) -> list[float] | None:
    """Wall seconds of each planned stage from the per-stage settings, or ``None`` (no per-stage
    budgets). ``plan`` is the method's ``stage_plan`` (items with ``kind`` and ``level``)."""
    sch = cfg.schedule
    if cfg.method == "pid":
        return None
    if cfg.method == "sac":
        seconds = sch.sac_seconds
        if seconds is None and sch.level_seconds is not None:
            seconds = sum(sch.level_seconds) + (sch.filter_seconds or 0.0) * (
                len(sch.level_seconds) - 1
            )
        return None if seconds is None else [float(seconds) / len(plan)] * len(plan)
    if sch.level_seconds is None:
        return None
    out = []
    for stage in plan:
        if stage.kind == "filter":
            if sch.filter_seconds is None:
                raise ConfigError(
                    "config field 'schedule.filter_seconds': needed with schedule.level_seconds "
                    "when a progressive run has filter stages"
                )
            out.append(float(sch.filter_seconds))
        else:
            out.append(float(sch.level_seconds[stage.level]))
    return out


def method_config(cfg: ExperimentConfig, n_levels: int, plan_of) -> object:
    """The :class:`MethodConfig` of a run; ``plan_of(method_config)`` returns its stage plan."""
    import dataclasses

    base = _base_config(cfg, n_levels)
    sch = cfg.schedule
    if cfg.method == "pid" or (sch.level_seconds is None and sch.sac_seconds is None):
        return base  # step budgets (and perhaps the total wall cap) only: no plan needed
    seconds = stage_seconds(cfg, plan_of(base))
    if seconds is None:
        return base
    total = float(sum(seconds))
    return dataclasses.replace(
        base, wall_budget_s=total, stage_wall_fractions=tuple(s / total for s in seconds)
    )
