"""The SAC baselines of the paper: plain SAC and SAC with multi-resolution (SAC w/ MR).

``sac``: SAC (:class:`mlprl.rl.sac.SAC`, one squashed-Gaussian actor on the flat window + s^i)
trained at the finest level only, for ``sac_steps`` steps (default: the progressive total,
sum(level_steps) + filter_steps per finer level).

``sac-mr``: the same single network trained coarse to fine, one stage per level (``base`` at
level 0, then ``finetune``), the buffer cleared at each switch. Level 0 gets ``level_steps[0]``
steps and each finer level ``level_steps[L] + filter_steps``, so the total and the per-level
split of environment steps equal the progressive method's (which spends its filter stage at
that level too).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from mlprl.rl.method import EnvFactory, StagePlan
from mlprl.rl.method_config import MethodConfig
from mlprl.rl.sac import SAC
from mlprl.rl.staged import StagedSACTrainer, with_walls


class SACBaseline(StagedSACTrainer):
    """``sac`` (finest level only) or ``sac-mr`` (coarse to fine, one network)."""

    _method_names = ("sac", "sac-mr")

    def __init__(
        self,
        env_factories: Sequence[EnvFactory],
        config: MethodConfig,
        multi_resolution: bool = False,
    ) -> None:
        self.multi_resolution = bool(multi_resolution)
        self.name = "sac-mr" if self.multi_resolution else "sac"
        super().__init__(env_factories, config)

    def _init_kwargs(self) -> dict[str, Any]:
        return {"multi_resolution": self.multi_resolution}

    def _make_plan(self) -> list[StagePlan]:
        c = self.config
        m = len(self.env_factories)
        if self.multi_resolution:
            if len(c.level_steps) != m:
                raise ValueError(
                    f"level_steps must have one entry per level ({m}), got {len(c.level_steps)}"
                )
            plan = [StagePlan("base", 0, c.level_steps[0])]
            plan += [
                StagePlan("finetune", lv, c.level_steps[lv] + c.filter_steps) for lv in range(1, m)
            ]
        else:
            total = (
                c.sac_steps
                if c.sac_steps is not None
                else sum(c.level_steps) + c.filter_steps * (len(c.level_steps) - 1)
            )
            plan = [StagePlan("base", m - 1, total)]
        return with_walls(plan, c)

    def _make_learner(self) -> SAC:
        return SAC(self.layout.flat_dim, self.action_dim, self.config.sac)
