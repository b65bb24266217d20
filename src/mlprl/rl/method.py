"""The interface every training method of mlprl offers, and the events it reports.

Every method (:mod:`mlprl.rl.registry` lists them) subclasses :class:`Method`: run it with
:meth:`Method.train` (resumable), evaluate with :meth:`Method.act` or
:meth:`Method.policy_variants`, checkpoint with :meth:`Method.save` / :meth:`Method.load`.
``Method.buffer_size`` (a read-only counter) was added to version 1 after its publication;
nothing else changed.

Environments. ``env_factories`` is a list, coarse to fine (index 0 = coarsest), of zero-argument
callables, each returning a fresh environment that follows the observation convention
(``Dict(proprio=window, task=s^i)``, already wrapped in
:class:`mlprl.envs.wrappers.HistoryWindow`) and fills ``info["lattice_updates"]``. A method makes
an environment the first time a stage needs that level and closes it when it moves to another
level. Resets are seeded from the method's own numpy generator, so a run is reproducible from
``MethodConfig.seed``.

Events. ``train(callback)`` calls ``callback(event)`` with one of :class:`StepEvent`,
:class:`EpisodeEvent`, :class:`StageEvent` (``event.type`` is ``"step"``, ``"episode"``,
``"stage_start"`` or ``"stage_end"``). If the callback returns ``False`` training stops after the
current step (the method stays resumable: call ``train`` again to continue).

Checkpoints. ``save(dir)`` writes atomically (a temporary sibling folder, then a rename) a folder
with ``manifest.json`` (method name, API version, config, counters, timeline, RNG states of the
method) plus ``*.pt`` files holding only tensors / plain dicts of tensors (``torch.load`` with
``weights_only=True`` reads them) and ``*.npz`` numpy arrays (replay buffer). ``load(dir,
env_factories)`` (or :func:`mlprl.rl.registry.load_method`) restores everything (modules, optimisers, entropy coefficient, buffer, stage
index, counters, RNG states). An episode that was running at save time is not resumed (the
simulation state of an arbitrary env cannot be saved): training resumes with a fresh episode.
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np

from mlprl.rl.method_config import MethodConfig

API_VERSION = 1
"""Version of this interface; stored in every checkpoint manifest."""

EnvFactory = Callable[[], gym.Env]
"""A zero-argument callable returning a windowed environment of one resolution level."""

StageKind = Literal["base", "filter", "residual", "finetune", "search"]
"""``base``: first SAC stage (progressive stage 1, plain SAC, first sac-mr level); ``filter``:
progressive filter stage; ``residual``: progressive residual stage; ``finetune``: sac-mr at a
finer level (same network, buffer cleared); ``search``: PID gain search."""


@dataclass(frozen=True)
class StepEvent:
    """One environment step of training."""

    global_step: int
    """Environment steps taken by the method so far, this one included."""
    stage: int
    """Index of the running stage in :attr:`Method.stage_plan`."""
    kind: StageKind
    """Kind of the running stage."""
    level: int
    """Ladder level (index into env_factories) of the step."""
    reward: float
    """Reward of the step."""
    terminated: bool
    """Gymnasium ``terminated`` of the step."""
    truncated: bool
    """Gymnasium ``truncated`` of the step."""
    info: dict[str, Any]
    """The env's info dict (``lattice_updates``, ``reward_terms``, ``diverged`` ...)."""
    metrics: dict[str, float]
    """Metrics of the last gradient update after this step (empty if none): ``losses/critic``..."""
    type: Literal["step"] = "step"


@dataclass(frozen=True)
class EpisodeEvent:
    """The end (terminated or truncated) of a training episode."""

    global_step: int
    stage: int
    kind: StageKind
    level: int
    episode_return: float
    """Sum of the episode's rewards."""
    episode_length: int
    """Steps of the episode."""
    terminated: bool
    """True if it ended by termination (early exit), False if by truncation."""
    type: Literal["episode"] = "episode"


@dataclass(frozen=True)
class StageEvent:
    """Start or end of a stage."""

    global_step: int
    stage: int
    kind: StageKind
    level: int
    type: Literal["stage_start", "stage_end"]
    reason: str = ""
    """For ``stage_end``: ``budget``, ``plateau``, ``wall`` (wall budget spent)."""


Event = StepEvent | EpisodeEvent | StageEvent
Callback = Callable[[Event], bool | None]
CheckpointHook = Callable[["Method", str], None]
"""``fn(method, reason)``, reason ``"periodic"`` or ``"stage_end"``, usually saving."""


@dataclass(frozen=True)
class StagePlan:
    """One planned stage."""

    kind: StageKind
    level: int
    """Ladder level it trains at."""
    steps: int
    """Step budget (environment steps)."""
    wall_s: float | None = None
    """Wall-clock budget of the stage, if any."""


class Method(abc.ABC):
    """A training method: progressive SAC, SAC, SAC w/ multi-resolution, or PID.

    Counters (read-only from outside): ``global_step`` (environment steps of training),
    ``buffer_size`` (transitions in the replay buffer),
    ``stage_index`` (index into ``stage_plan`` of the running or next stage; ``len(stage_plan)``
    when finished), ``lattice_updates_total`` (sum of ``info["lattice_updates"]`` over every reset
    and step of training), ``stage_timeline`` (one dict per started stage: ``stage``, ``kind``,
    ``level``, ``start_step``, ``end_step``, ``wall_s``, ``lattice_updates``, ``end_reason``).
    """

    name: str = ""
    env_factories: list[EnvFactory]
    config: MethodConfig
    global_step: int
    stage_index: int
    lattice_updates_total: int
    stage_timeline: list[dict[str, Any]]

    @property
    @abc.abstractmethod
    def stage_plan(self) -> list[StagePlan]:
        """The stages this method runs, in order."""

    @property
    def buffer_size(self) -> int:
        """Transitions now held in the replay buffer (``buffer.size``); 0 for a method without
        one (``pid``)."""
        buffer = getattr(self, "buffer", None)
        return 0 if buffer is None else int(buffer.size)

    @property
    def finished(self) -> bool:
        """True once every stage of the plan has ended (or the wall budget is spent)."""
        return self.stage_index >= len(self.stage_plan)

    @abc.abstractmethod
    def train(self, callback: Callback | None = None) -> None:
        """Run (or resume) training until every stage budget is spent or the callback says stop."""

    @abc.abstractmethod
    def act(self, obs: dict[str, np.ndarray], deterministic: bool = True) -> np.ndarray:
        """Action in the env's action space [-1, 1]^A for one windowed Dict observation."""

    @abc.abstractmethod
    def policy_variants(self) -> dict[str, Callable[[dict[str, np.ndarray]], np.ndarray]]:
        """Deterministic policies to evaluate at the finest level.

        Progressive: ``"step1"`` (base only, no filter: the raw finest window fed to the base
        policy), ``"step2"`` (base on the filtered state), ``"step3"`` (+ residuals, the full
        policy, same as ``act``), each available once its stage has started; other methods:
        ``{"final": act}``.
        """

    @abc.abstractmethod
    def save(self, directory: str | Path) -> Path:
        """Write a complete checkpoint to ``directory`` atomically; returns the path."""

    @classmethod
    @abc.abstractmethod
    def load(cls, directory: str | Path, env_factories: Sequence[EnvFactory]) -> Method:
        """Rebuild a method from :meth:`save`'s folder (envs are not saved: pass the factories)."""

    def set_checkpoint_hook(self, every_steps: int | None, fn: CheckpointHook | None) -> None:
        """Call ``fn(self, "periodic")`` every ``every_steps`` environment steps of training and
        ``fn(self, "stage_end")`` after every stage end (``every_steps=None``: stage ends only;
        ``fn=None`` removes the hook). The hook's wall time is excluded from the wall budgets."""
        if every_steps is not None and int(every_steps) < 1:
            raise ValueError(f"every_steps must be >= 1 or None, got {every_steps}")
        self._ckpt_every = None if every_steps is None else int(every_steps)
        self._ckpt_fn = fn

    @abc.abstractmethod
    def close(self) -> None:
        """Close any environment the method holds."""
