"""The PID baseline of the paper (``pid``): a PID controller on the attitude error with an
automatic gain search.

- Reading the observation (jet-task convention; the env exposes the divisors as
  ``env.unwrapped.obs_scales`` with keys ``angle``, ``angular_velocity``, ``goal``,
  ``integral_error``): the current o_t is the last two entries of the window,
  ``angle = proprio[-2] * scale_angle``, ``omega = proprio[-1] * scale_angular_velocity``;
  ``goal = task[0] * scale_goal``, ``I = task[1] * scale_integral_error`` (the env's
  discounted integral of the error).
- Control law: ``e = goal - angle``, ``de/dt = -omega`` (constant goal),
  ``u = Kp e + Ki I - Kd omega``.
- Mapping to the two jet actions: direction ``a0 = clip(u / band, -1, 1)`` (the sign of u picks
  the side of the jet, saturating once |u| > band = ``direction_band``); speed
  ``a1 = 2 sqrt(min(|u|, 1)) - 1``: the jet's reaction torque grows with the square of its speed
  (momentum flux rho A v^2), so a speed proportional to sqrt|u| makes the torque proportional to
  |u| and the loop linear below saturation; u = 0 switches the jet off (a1 = -1).
- Gain search (deterministic, ``search_evaluations`` candidates in total): each candidate
  (Kp, Ki, Kd) is scored by the mean, over the tuning goals, of the episode return at the tuning
  level, an early exit being charged its remaining steps (horizon - length) times
  min(0, worst step reward of the episode). First a grid in log10 space (Kp in [10^-0.5, 10^1.5],
  Ki in [10^-3, 10^-1], Kd in [10^-1.5, 10^0.5]; 3 points per axis if the budget allows 54
  candidates, else 2 if it allows 16, else the centre), then Nelder-Mead (scipy) in log10 space
  from the best grid point with the rest of the budget (restarted from the best point with a
  halved simplex when it converges early). The best candidate's gains are kept and saved with
  the run, together with every candidate's score (``search_log``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from scipy.optimize import minimize

from mlprl.rl.checkpoint import read_manifest, write_checkpoint
from mlprl.rl.method import (
    API_VERSION,
    Callback,
    EnvFactory,
    EpisodeEvent,
    Event,
    Method,
    StageEvent,
    StagePlan,
    StepEvent,
)
from mlprl.rl.method_config import MethodConfig
from mlprl.rl.staged import check_spaces, with_walls

OBS_SCALE_KEYS = ("angle", "angular_velocity", "goal", "integral_error")
"""Keys the PID needs in ``env.unwrapped.obs_scales``."""

LOG10_GAIN_RANGES: tuple[tuple[float, float], ...] = ((-0.5, 1.5), (-3.0, -1.0), (-1.5, 0.5))
"""log10 search ranges of (Kp, Ki, Kd) for the grid phase."""


class _Stop(Exception):
    """Raised inside the search when the callback asks to stop."""


def pid_action(
    obs: dict[str, np.ndarray], gains: Sequence[float], scales: dict[str, float], band: float
) -> np.ndarray:
    """The PID's jet action for one windowed observation (see the module docstring)."""
    p = np.asarray(obs["proprio"], dtype=np.float64).reshape(-1)
    t = np.asarray(obs["task"], dtype=np.float64).reshape(-1)
    angle = p[-2] * scales["angle"]
    omega = p[-1] * scales["angular_velocity"]
    goal = t[0] * scales["goal"]
    integral = t[1] * scales["integral_error"]
    kp, ki, kd = gains
    u = kp * (goal - angle) + ki * integral - kd * omega
    direction = float(np.clip(u / band, -1.0, 1.0))
    speed = 2.0 * math.sqrt(min(abs(u), 1.0)) - 1.0
    return np.array([direction, speed], dtype=np.float32)


def _horizon(env: gym.Env, cap: int) -> int:
    e: Any = env
    while e is not None:
        if isinstance(e, gym.wrappers.TimeLimit):
            return min(int(e._max_episode_steps), cap)
        e = getattr(e, "env", None)
    spec = getattr(env, "spec", None)
    if spec is not None and spec.max_episode_steps:
        return min(int(spec.max_episode_steps), cap)
    return cap


class PIDBaseline(Method):
    """PID on the attitude error with an automatic gain search (see the module docstring)."""

    name = "pid"

    def __init__(self, env_factories: Sequence[EnvFactory], config: MethodConfig) -> None:
        self.env_factories = list(env_factories)
        if not self.env_factories:
            raise ValueError("env_factories must hold at least one factory")
        self.config = config
        n = len(self.env_factories)
        level = config.pid.tuning_level
        if not -n <= level < n:
            raise ValueError(f"pid.tuning_level must be in [-{n}, {n - 1}], got {level}")
        self.tuning_level = level % n
        env = self.env_factories[self.tuning_level]()
        self.layout, self.action_dim = check_spaces(env)
        if self.action_dim != 2:
            raise ValueError(
                f"the PID drives the two jet actions; env action dim is {self.action_dim}"
            )
        scales = getattr(env.unwrapped, "obs_scales", None)
        if not isinstance(scales, dict) or any(k not in scales for k in OBS_SCALE_KEYS):
            raise ValueError(
                f"env.unwrapped.obs_scales must be a dict with keys {OBS_SCALE_KEYS},"
                f" got {scales!r}"
            )
        self.obs_scales = {k: float(scales[k]) for k in OBS_SCALE_KEYS}
        self.horizon = _horizon(env, config.pid.episode_steps_cap)
        self._env: gym.Env | None = env
        pid = config.pid
        self._plan = [
            StagePlan(
                "search",
                self.tuning_level,
                pid.search_evaluations * len(pid.tuning_goals_rad) * self.horizon,
            )
        ]
        self._plan = with_walls(self._plan, config)
        self.gains: tuple[float, float, float] | None = (
            None if pid.gains is None else tuple(pid.gains)
        )
        self.search_log: list[dict[str, Any]] = []
        self._cache: dict[tuple[float, ...], float] = {}
        self.global_step = 0
        self.stage_index = 0
        self.lattice_updates_total = 0
        self.stage_timeline: list[dict[str, Any]] = []
        self._ckpt_every: int | None = None
        self._ckpt_fn = None
        self._callback: Callback | None = None
        self._stop = False
        self._train_wall_s = 0.0

    @property
    def stage_plan(self) -> list[StagePlan]:
        return list(self._plan)

    # ------------------------------------------------------------------ acting
    def act(self, obs: dict[str, np.ndarray], deterministic: bool = True) -> np.ndarray:
        if self.gains is None:
            raise ValueError(
                "PID gains are not set: call train() (gain search) or give config.pid.gains"
            )
        return pid_action(obs, self.gains, self.obs_scales, self.config.pid.direction_band)

    def policy_variants(self) -> dict[str, Callable[[dict[str, np.ndarray]], np.ndarray]]:
        return {"final": lambda obs: self.act(obs)}

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
        self._env = None

    # ------------------------------------------------------------------ search
    def _emit(self, event: Event) -> None:
        if self._callback is not None and self._callback(event) is False:
            self._stop = True

    def _episode(self, gains: tuple[float, float, float], goal: float) -> float:
        if self._env is None:
            self._env = self.env_factories[self.tuning_level]()
        env, entry = self._env, self.stage_timeline[-1]
        obs, info = env.reset(seed=self.config.seed, options={"goal": goal})
        lat = int(info.get("lattice_updates", 0))
        self.lattice_updates_total += lat
        entry["lattice_updates"] += lat
        total, worst, length, terminated = 0.0, 0.0, 0, False
        band = self.config.pid.direction_band
        while length < self.horizon:
            t0 = time.perf_counter()
            obs, reward, terminated, truncated, info = env.step(
                pid_action(obs, gains, self.obs_scales, band)
            )
            dt = time.perf_counter() - t0
            self._train_wall_s += dt
            entry["wall_s"] += dt
            reward = float(reward)
            total += reward
            worst = min(worst, reward)
            length += 1
            self.global_step += 1
            lat = int(info.get("lattice_updates", 0))
            self.lattice_updates_total += lat
            entry["lattice_updates"] += lat
            self._emit(
                StepEvent(
                    self.global_step,
                    0,
                    "search",
                    self.tuning_level,
                    reward,
                    bool(terminated),
                    bool(truncated),
                    info,
                    {},
                )
            )
            if terminated or truncated:
                break
            if self._stop:
                raise _Stop  # the partial evaluation is dropped (its cost stays counted)
        self._emit(
            EpisodeEvent(
                self.global_step, 0, "search", self.tuning_level, total, length, bool(terminated)
            )
        )
        if terminated:
            total += (self.horizon - length) * worst
        return total

    def _score(self, log_gains: np.ndarray) -> float:
        key = tuple(round(float(x), 10) for x in log_gains)
        if key in self._cache:
            return self._cache[key]
        if self._out_of_budget():
            raise _Stop
        gains = tuple(float(10.0**x) for x in key)
        step_before = self.global_step
        returns = [self._episode(gains, g) for g in self.config.pid.tuning_goals_rad]
        score = float(np.mean(returns))
        self._cache[key] = score
        self.search_log.append(
            {"gains": list(gains), "score": score, "steps": self.global_step - step_before}
        )
        # Periodic checkpoints are taken between candidate evaluations (never mid-episode).
        if self._ckpt_fn is not None and self._ckpt_every is not None:
            if self.global_step // self._ckpt_every > step_before // self._ckpt_every:
                self._ckpt_fn(self, "periodic")
        if self._stop:
            raise _Stop
        return score

    def _out_of_budget(self) -> bool:
        c = self.config
        if not self._cache:
            return False  # at least one candidate is always scored
        if len(self._cache) >= c.pid.search_evaluations:
            return True
        return c.wall_budget_s is not None and self._train_wall_s >= c.wall_budget_s

    def _grid(self) -> tuple[list[np.ndarray], int]:
        budget = self.config.pid.search_evaluations
        g = 3 if budget >= 54 else 2 if budget >= 16 else 1
        axes = [[lo + (hi - lo) * (i + 0.5) / g for i in range(g)] for lo, hi in LOG10_GAIN_RANGES]
        return [np.array([a, b, c]) for a in axes[0] for b in axes[1] for c in axes[2]], g

    def _search(self) -> None:
        grid, g = self._grid()
        for x in grid:
            self._score(x)
        steps = np.array([(hi - lo) / (2 * g) for lo, hi in LOG10_GAIN_RANGES])
        # Nelder-Mead from the best point so far; restarted with a halved simplex while it
        # converges before the budget is spent (a revisited point costs no new evaluation).
        while True:
            remaining = self.config.pid.search_evaluations - len(self._cache)
            if remaining <= 0:
                return
            x0 = np.array(max(self._cache.items(), key=lambda kv: kv[1])[0])
            simplex = np.vstack([x0] + [x0 + np.eye(3)[i] * steps[i] for i in range(3)])
            before = len(self._cache)
            try:  # the evaluation budget is enforced by _score (raises _Stop when spent)
                minimize(
                    lambda x: -self._score(x),
                    x0,
                    method="Nelder-Mead",
                    options={
                        "maxfev": 10 * remaining + 10,
                        "initial_simplex": simplex,
                        "xatol": 1e-3,
                        "fatol": 1e-3,
                    },
                )
            except _Stop:
                if self._stop:
                    raise
                return
            if len(self._cache) == before:
                return
            steps = steps / 2.0

    def train(self, callback: Callback | None = None) -> None:
        if self.finished:
            return
        self._callback = callback
        self._stop = False
        plan = self._plan[0]
        try:
            if not self.stage_timeline:
                self.stage_timeline.append(
                    {
                        "stage": 0,
                        "kind": "search",
                        "level": plan.level,
                        "start_step": self.global_step,
                        "end_step": None,
                        "wall_s": 0.0,
                        "lattice_updates": 0,
                        "end_reason": None,
                    }
                )
                self._emit(StageEvent(self.global_step, 0, "search", plan.level, "stage_start"))
            if self.config.pid.gains is None:
                try:
                    self._search()
                except _Stop:
                    if self._stop:
                        return
                best = max(self._cache.items(), key=lambda kv: kv[1])[0]
                self.gains = tuple(float(10.0**x) for x in best)
            entry = self.stage_timeline[-1]
            entry["end_step"] = self.global_step
            wall = (
                self.config.wall_budget_s is not None
                and self._train_wall_s >= self.config.wall_budget_s
            )
            entry["end_reason"] = "wall" if wall else "budget"
            self.stage_index = 1
            self._emit(
                StageEvent(
                    self.global_step, 0, "search", plan.level, "stage_end", entry["end_reason"]
                )
            )
            self.close()
            if self._ckpt_fn is not None:
                self._ckpt_fn(self, "stage_end")
        finally:
            self._callback = None

    # ------------------------------------------------------------------ checkpoints
    def save(self, directory: str | Path) -> Path:
        manifest = {
            "method": self.name,
            "api_version": API_VERSION,
            "config": self.config.to_dict(),
            "n_levels": len(self.env_factories),
            "gains": None if self.gains is None else list(self.gains),
            "obs_scales": self.obs_scales,
            "horizon": self.horizon,
            "cache": [[*k, v] for k, v in self._cache.items()],
            "search_log": self.search_log,
            "counters": {
                "global_step": self.global_step,
                "stage_index": self.stage_index,
                "lattice_updates_total": self.lattice_updates_total,
                "train_wall_s": self._train_wall_s,
            },
            "stage_timeline": self.stage_timeline,
        }
        return write_checkpoint(directory, manifest)

    @classmethod
    def load(cls, directory: str | Path, env_factories: Sequence[EnvFactory]) -> PIDBaseline:
        m = read_manifest(directory)
        if m.get("method") != "pid":
            raise ValueError(f"checkpoint holds method {m.get('method')!r}, not 'pid'")
        method = cls(env_factories, MethodConfig.from_dict(m["config"]))
        method.gains = None if m["gains"] is None else tuple(float(g) for g in m["gains"])
        method._cache = {tuple(float(x) for x in row[:3]): float(row[3]) for row in m["cache"]}
        method.search_log = list(m["search_log"])
        c = m["counters"]
        method.global_step = int(c["global_step"])
        method.stage_index = int(c["stage_index"])
        method.lattice_updates_total = int(c["lattice_updates_total"])
        method._train_wall_s = float(c["train_wall_s"])
        method.stage_timeline = list(m["stage_timeline"])
        return method
