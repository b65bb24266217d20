"""Unit checks of the experiment pieces: metrics, intervals, run-folder files, checkpoints, costs."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from mlprl.experiments.config import ConfigError, build_config
from mlprl.experiments.costs import CostMeter, MeteredEnv
from mlprl.experiments.envs import make_env, plan_ladder, resolve_level, task_suite
from mlprl.experiments.evaluate import parse_task
from mlprl.experiments.metrics import mean_ci95, summarize, task_result
from mlprl.experiments.runfolder import (
    CheckpointStore,
    MetricsLog,
    atomic_write_json,
    read_json,
    read_metrics,
    run_name,
)

TOY = {"env": {"id": "mlprl/ToyAttitude-v0", "ladder": "default"}}


def test_task_metrics_by_hand() -> None:
    """A 6-step episode towards 10 deg, errors (deg) 9, 2, 0.5, -0.9, 1.5, 0.2 (tolerance 1 deg):
    stable steps 3 (0.5, -0.9, 0.2), longest run 2, success needs 2 consecutive steps."""
    goal = math.radians(10.0)
    errors_deg = np.array([9.0, 2.0, 0.5, -0.9, 1.5, 0.2])
    angles = goal - np.radians(errors_deg)
    rewards = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    r = task_result(goal, angles, rewards, terminated=False, success_steps=2)
    assert (r.steps, r.stable_steps, r.longest_stable_run, r.success) == (6, 3, 2, True)
    assert r.avg_reward_per_step == pytest.approx(3.5, abs=1e-12)
    assert r.final_error_deg == pytest.approx(0.2, abs=1e-9)
    r3 = task_result(goal, angles, rewards, terminated=True, success_steps=3)
    assert (r3.success, r3.pre_exit) == (False, True)
    s = summarize([r, r3])
    assert (s.pre_exits, s.success_ratio, s.stable_duration) == (1, 0.5, 3.0)


def test_mean_ci95_matches_student_t() -> None:
    """[1, 2, 3]: mean 2, s = 1, t_{0.975, 2} = 4.302653 (tables), half = 4.302653 / sqrt(3)."""
    mean, half = mean_ci95([1.0, 2.0, 3.0])
    assert mean == 2.0
    assert half == pytest.approx(4.302653 / math.sqrt(3.0), rel=1e-6)
    assert mean_ci95([5.0]) == (5.0, None)


def test_run_name_and_atomic_json(tmp_path: Path) -> None:
    assert run_name("jfc", "sac", 3, when=0.0).startswith("jfc__sac__3__19")
    atomic_write_json(tmp_path / "a.json", {"x": np.float32(1.5), "y": np.arange(2)})
    assert read_json(tmp_path / "a.json") == {"x": 1.5, "y": [0, 1]}
    assert not list(tmp_path.glob(".*tmp"))


def test_checkpoint_store_keeps_the_last_good_one(tmp_path: Path) -> None:
    store = CheckpointStore(tmp_path / "ck", keep_periodic=2)

    def writer(text: str):
        return lambda d: (d / "method").mkdir() or (d / "method" / "w.txt").write_text(text)

    for step in (100, 200, 300):
        store.save(step, "periodic", writer(str(step)), {"k": step})
    store.save(350, "stage_end", writer("350"), {})
    store.save(400, "periodic", writer("400"), {})
    steps = [i.step for i in store.list()]
    assert steps == [300, 350, 400]  # two newest periodic + every stage end
    # a kill during a save leaves only a temporary folder: the latest stays readable
    (tmp_path / "ck" / ".tmp-step-000000500-x").mkdir()
    (tmp_path / "ck" / "step-000000600").mkdir()  # renamed but no runner.json: incomplete
    assert store.latest().step == 400
    assert (store.latest().path / "method" / "w.txt").read_text() == "400"
    assert store.runner_state(store.resolve("300"))["k"] == 300
    with pytest.raises(ValueError, match="not found"):
        store.resolve("step-7")
    assert store.clean_partial()


def test_metrics_log_truncates_after_a_step(tmp_path: Path) -> None:
    path = tmp_path / "metrics.csv"
    log = MetricsLog(path)
    for step in (10, 20, 30):
        log.log(step, 0.1 * step, 100 * step, 0, 0, {"a": step, "b": -step})
    log.close()
    with open(path, "a") as fh:
        fh.write("40,4.0,400,0,0,a")  # a line cut by a kill
    assert [r["step"] for r in read_metrics(path, ["a"])] == [10, 20, 30]
    assert MetricsLog.truncate_after(path, 20) == 2
    rows = read_metrics(path)
    assert [(r["step"], r["key"], r["value"]) for r in rows] == [
        (10, "a", 10.0), (10, "b", -10.0), (20, "a", 20.0), (20, "b", -20.0)
    ]
    log = MetricsLog(path)
    log.log(30, 3.0, 3000, 1, 1, {"a": 31.0})
    log.close()
    assert [r["step"] for r in read_metrics(path, ["a"])] == [10, 20, 30]


def test_ladder_plan_levels_and_suite() -> None:
    cfg = build_config({**TOY, "env": {**TOY["env"], "levels": [0, 2]}})
    plan = plan_ladder(cfg.env)
    assert plan.ladder_levels == (0, 2)
    assert [k["level"] for k in plan.make_kwargs] == [0, 2]
    bad = build_config({**TOY, "env": {**TOY["env"], "levels": [0, 3]}})
    with pytest.raises(ConfigError, match="env.levels"):
        plan_ladder(bad.env)
    with pytest.raises(ConfigError, match="devices.sim_device"):
        plan_ladder(cfg.env, "cuda")
    tasks = task_suite(cfg.env.id, "jfc21")
    assert len(tasks) == 21
    assert [round(math.degrees(t.goal_rad)) for t in tasks] == list(range(-50, 51, 5))
    assert resolve_level("finest", 3) == 2 and resolve_level(-2, 3) == 1
    with pytest.raises(ValueError):
        resolve_level(3, 3)
    assert parse_task("25", tasks, "attitude").goal_rad == pytest.approx(math.radians(25))
    assert parse_task("#3", tasks, "attitude") is tasks[3]
    with pytest.raises(ValueError, match="degrees"):
        parse_task("95", tasks, "attitude")


def test_cost_meter_counts_steps_and_lattice_updates() -> None:
    """The toy env reports cells x sub-steps lattice updates per control step (16 cells here)."""
    cfg = build_config(TOY)
    plan = plan_ladder(cfg.env)
    meter = CostMeter(len(plan.make_kwargs))
    env = MeteredEnv(make_env(plan, 0, cfg.env), meter, 0)
    env.reset(seed=0, options={"goal": 0.2})
    total = 0
    for _ in range(5):
        *_, info = env.step(np.array([0.5, 0.0], dtype=np.float32))
        total += info["lattice_updates"]
    c = meter.levels[0]
    assert (c.steps, c.resets, c.lattice_updates) == (5, 1, total)
    assert total == 5 * env.unwrapped.lattice_updates_per_step
    assert c.sim_s > 0
    state = meter.state_dict()
    other = CostMeter(len(plan.make_kwargs))
    other.load_state_dict(state)
    assert other.state_dict() == state


def test_demo_plan_gives_equal_wall_time() -> None:
    """Hypothetical costs (2 ms and 40 ms per control step, 8 ms per update, 100-step episodes):
    progressive (base + filter + residual seconds) and SAC get the same training seconds, and the
    slowest lane's predicted total fits the target minutes."""
    from mlprl.experiments.demo import load_demo, plan_demo

    demo, cfg = load_demo(Path(__file__).resolve().parents[1] / "configs" / "demo.yaml", [])
    costs = {
        "levels": [{"level": 0, "step_s": 0.002}, {"level": 1, "step_s": 0.040}],
        "update_s": 0.008,
        "horizon": 100,
    }
    plan = plan_demo(demo, cfg, costs)
    prog, sac = plan["configs"]["progressive"].schedule, plan["configs"]["sac"].schedule
    assert sum(prog.level_seconds) + prog.filter_seconds == pytest.approx(sac.sac_seconds, abs=0.2)
    assert plan["lanes"] == [["progressive"], ["sac", "pid"]]
    lane_b = sum(plan["predicted_fixed_s"][m] for m in ("sac", "pid")) + sac.sac_seconds
    assert lane_b + demo.report_s == pytest.approx(demo.minutes * 60.0, abs=1.0)
    with pytest.raises(ConfigError, match="--minutes"):
        plan_demo(demo.model_copy(update={"minutes": 5.0}), cfg, costs)
