"""The demo planner's fallback chain and the thread settings its cost probe relies on.

The chain is driven with hypothetical costs 10x slower than the 2-core AMD EPYC (AVX2) VM the
project runs on (measured there by the planner: 20.6 / 106 / 616 ms per control step at the jet
``cpu`` ladder's 64x128 / 128x256 / 256x512, about 39 ms per SAC update of 256-unit networks):
the demo must still end with a plan, never with an error.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from mlprl.experiments.config import ConfigError
from mlprl.experiments.demo import choose_plan, load_demo_variants

DEMO = Path(__file__).resolve().parents[1] / "configs" / "demo.yaml"

# seconds per control step on the reference VM, by (ladder, ladder level)
VM_STEP_S = {("cpu", 0): 0.0206, ("cpu", 1): 0.106, ("cpu", 2): 0.616,
             ("tiny", 0): 0.0060, ("tiny", 1): 0.0206}


class FakeProbe:
    """Costs from the table above times ``slowdown``; a SAC update scales with the hidden
    width squared (39 ms at 256 units on the VM). Records the variants asked for."""

    def __init__(self, slowdown: float) -> None:
        self.slowdown = slowdown
        self.asked: list[tuple[str, tuple[int, ...]]] = []

    def costs(self, cfg):
        levels = list(cfg.env.levels)
        self.asked.append((cfg.env.ladder, tuple(levels)))
        width = cfg.sac.hidden_sizes[0]
        return {
            "levels": [{"level": i, "make_kwargs": {"level": lvl, "ladder": cfg.env.ladder},
                        "step_s": self.slowdown * VM_STEP_S[(cfg.env.ladder, lvl)]}
                       for i, lvl in enumerate(levels)],
            "update_s": self.slowdown * 0.039 * (width / 256) ** 2,
            "horizon": int(cfg.env.max_episode_steps),
        }


def test_fallback_chain_reaches_the_cheapest_variant_at_10x_slower(capsys) -> None:
    """10x slower than the VM: every variant is tried in the order of configs/demo.yaml, and
    only the cheapest (tiny ladder, 11 tasks, 64-unit networks, 60-step episodes) fits the 15
    minutes; it is planned with at least ``min_train_s`` per learning method."""
    variants = load_demo_variants(DEMO, [])
    assert len(variants) >= 5
    probe = FakeProbe(10.0)
    plan, demo, cfg, notes = choose_plan(variants, probe)
    assert len(probe.asked) == len(variants)
    assert probe.asked[0] == ("cpu", (0, 2)) and probe.asked[-1] == ("tiny", (0, 1))
    assert cfg.env.ladder == "tiny" and cfg.eval.suite == "jfc11"
    assert cfg.sac.hidden_sizes == [64, 64] and cfg.env.max_episode_steps == 60
    assert demo.minutes == 15.0 and plan["train_s_per_method"] >= demo.min_train_s
    assert sum(n.startswith("Demo variant") for n in notes) == len(variants) - 1
    assert "did not fit" in capsys.readouterr().out
    for c in plan["configs"].values():  # the plan's configs are the cheapest variant's
        assert c.env.ladder == "tiny" and c.devices.learner_threads == 1


def test_when_nothing_fits_the_cheapest_variant_runs_longer_with_a_reason(capsys) -> None:
    """40x slower than the VM: nothing fits, and the cheapest variant is planned anyway with
    the minutes it needs, with a note saying by how much the demo exceeds 15 minutes and why."""
    variants = load_demo_variants(DEMO, [])
    probe = FakeProbe(40.0)
    plan, demo, cfg, notes = choose_plan(variants, probe)
    assert len(probe.asked) == len(variants) + 1  # every variant, then the last again
    assert cfg.env.ladder == "tiny" and cfg.env.max_episode_steps == 60
    assert demo.minutes > 15.0 and plan["minutes"] == demo.minutes
    assert plan["train_s_per_method"] >= demo.min_train_s - 1e-6
    assert sum(n.startswith("Demo variant") for n in notes) == len(variants)
    assert "min over the target" in notes[-1] and "cheapest" in notes[-1]
    assert "min over the target" in capsys.readouterr().out


def test_fallback_chain_stops_at_the_first_variant_that_fits() -> None:
    """At the VM's own costs the 256x512 finest level does not fit 15 minutes (one 21-task
    suite evaluation alone takes 21 x 100 x 0.62 s = 22 min) but a cheaper variant does, and the
    planner stops there without an overrun."""
    variants = load_demo_variants(DEMO, [])
    probe = FakeProbe(1.0)
    plan, demo, cfg, notes = choose_plan(variants, probe)
    assert probe.asked[0] == ("cpu", (0, 2)) and len(probe.asked) < len(variants)
    assert cfg.env.levels != [0, 2] and demo.minutes == 15.0
    assert not any("over the target" in n for n in notes)
    assert plan["train_s_per_method"] >= demo.min_train_s


def test_a_variant_that_barely_fits_is_passed_over_for_one_with_useful_training() -> None:
    """At 0.7x the table's costs (about what the planner measured on the VM in the last demo) the
    full-suite 64x128 -> 128x256 variant fits with about 100 s of training per method, less than
    ``useful_train_s``; the planner goes on to the next variant (11 tasks, 128-unit networks),
    which leaves more, and says why it passed over the first."""
    variants = load_demo_variants(DEMO, [])
    plan, demo, cfg, notes = choose_plan(variants, FakeProbe(0.7))
    assert cfg.env.levels == [0, 1] and cfg.sac.hidden_sizes == [128, 128]
    assert plan["train_s_per_method"] >= demo.useful_train_s
    passed = [n for n in notes if "fits but leaves only" in n]
    assert len(passed) == 1 and "'cpu ladder 64x128 -> 128x256'" in passed[0]


def test_with_no_variant_leaving_useful_training_the_first_that_fits_runs() -> None:
    """If no variant reaches ``useful_train_s``, the first that fits at all runs (not the
    cheapest), and a note says so; every variant is measured once."""
    variants = load_demo_variants(DEMO, ["demo.useful_train_s=100000"])
    probe = FakeProbe(1.0)
    plan, demo, cfg, notes = choose_plan(variants, probe)
    assert len(probe.asked) == len(variants)
    assert cfg.env.ladder == "cpu" and cfg.sac.hidden_sizes == [128, 128]
    assert demo.min_train_s <= plan["train_s_per_method"] < demo.useful_train_s
    assert "No variant leaves demo.useful_train_s" in notes[-1]


def test_overrun_error_setting_stops_with_the_minutes_needed() -> None:
    """``demo.overrun: error`` keeps the old behaviour: a one-line error naming --minutes."""
    variants = load_demo_variants(DEMO, ["demo.overrun=error"])
    with pytest.raises(ConfigError, match="--minutes"):
        choose_plan(variants, FakeProbe(40.0))


def test_user_overrides_hold_in_every_variant() -> None:
    """A --set on the command line wins over a fallback's own setting."""
    variants = load_demo_variants(DEMO, ["sac.batch_size=32", "demo.minutes=7"])
    assert all(c.sac.batch_size == 32 and d.minutes == 7 for _, d, c in variants)


def test_learner_threads_hold_after_numba_starts_its_pool() -> None:
    """numba's OpenMP layer shares torch's libgomp and sets OpenMP's thread count when its pool
    starts; ``apply_devices`` must leave torch at the requested count (fresh interpreter)."""
    code = textwrap.dedent("""
        import torch
        from mlprl.experiments.config import build_config
        from mlprl.experiments.runner import apply_devices
        cfg = build_config({"env": {"id": "mlprl/ToyAttitude-v0"},
                            "devices": {"sim_threads": 1, "learner_threads": 1}})
        apply_devices(cfg)
        import numba, numpy as np
        @numba.njit(parallel=True)
        def f(a):
            for i in numba.prange(a.size):
                a[i] += 1.0
        f(np.zeros(64))
        print(torch.get_num_threads())
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "1"


def test_demo_rollout_is_async_only_with_two_cores_per_lane() -> None:
    """auto: two lanes on 2 cores run serial (two jobs at once beat one overlapped job);
    on 4 cores each lane gets a simulation worker; an explicit setting wins."""
    from mlprl.experiments.demo import demo_rollout

    demo = load_demo_variants(DEMO, [])[0][1]
    assert demo_rollout(demo, 2, cores=2) == "serial"
    assert demo_rollout(demo, 2, cores=4) == "async"
    assert demo_rollout(demo.model_copy(update={"rollout": "async"}), 2, cores=2) == "async"


def test_progressive_budget_leaves_room_for_the_residual_gate() -> None:
    """The residual gate's episodes count as training time, so the planner takes their predicted
    cost (2 x residual_gate_episodes x max_episode_steps x the fine level's step cost) out of the
    residual stage: base + filter + residual + gate = the budget every learner gets; with the
    gate off the residual stage gets that time back."""
    from mlprl.experiments.demo_plan import plan_demo

    variants = load_demo_variants(DEMO, ["progressive.residual_gate_episodes=10"])
    plan, demo, cfg, _ = choose_plan(variants, FakeProbe(0.5))
    step_s = plan["costs"]["levels"][-1]["step_s"]
    gate = plan["progressive_gate_seconds"][-1]
    assert gate == pytest.approx(2 * 10 * cfg.env.max_episode_steps * step_s)
    base, resid = plan["progressive_level_seconds"]
    assert base + plan["progressive_filter_seconds"] + resid + gate == pytest.approx(
        plan["train_s_per_method"])
    off = cfg.model_copy(update={"progressive": cfg.progressive.model_copy(
        update={"residual_gate_episodes": 0})})
    plan0 = plan_demo(demo, off, plan["costs"])
    assert plan0["progressive_gate_seconds"] == [0.0]
    assert plan0["progressive_level_seconds"][-1] == pytest.approx(resid + gate)
