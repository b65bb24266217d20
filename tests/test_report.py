"""``mlprl report`` on hand-made run folders: multi-seed aggregation and the table layouts.

Three seeds of one method with average rewards per step 1, 2, 3: the Table II cell must read
``2.000 ± 2.484`` (mean 2, sample s.d. 1, t_{0.975,2} = 4.302653, half width 4.302653/sqrt(3)).
"""

from __future__ import annotations

from pathlib import Path

from mlprl.experiments.config import build_config, dump_config
from mlprl.experiments.report import fmt_stat, write_report
from mlprl.experiments.runfolder import MetricsLog, atomic_write_json, read_json


def _task(label: str, reward: float, stable: int, success: bool) -> dict:
    return {
        "goal_deg": 0.0, "steps": 10, "total_reward": 10 * reward, "avg_reward_per_step": reward,
        "pre_exit": False, "diverged": False, "stable_steps": stable, "longest_stable_run": stable,
        "success": success, "final_error_deg": 0.5, "lattice_updates": 0, "wall_s": 0.0,
        "task": label, "reward_terms": {}, "index": 0,
    }


def _fake_run(root: Path, method: str, seed: int, reward: float, wall: float) -> Path:
    run = root / f"toy__{method}__{seed}__20260101-000000"
    run.mkdir(parents=True)
    cfg = build_config({"method": method, "seed": seed,
                        "env": {"id": "mlprl/ToyAttitude-v0", "ladder": "default", "levels": [0, 1]}})
    (run / "config.yaml").write_text(dump_config(cfg))
    tasks = [_task("-5°", reward, 12, True), _task("+5°", reward, 0, False)]
    summary = {"n_tasks": 2, "avg_reward_per_step": reward, "pre_exits": 0,
               "stable_duration": 6.0, "success_ratio": 0.5, "lattice_updates": 0}
    policies = {"final": {"summary": summary, "tasks": tasks}}
    if method == "progressive":
        for k, r in (("step1", reward - 1), ("step2", reward - 0.5), ("step3", reward)):
            policies[k] = {"summary": dict(summary, avg_reward_per_step=r), "tasks": tasks}
    atomic_write_json(run / "eval" / "final.json",
                      {"suite": "jfc21", "level": 1, "level_label": "L1", "checkpoint": "step-1",
                       "policies": policies})
    timeline = [{"stage": 0, "kind": "base", "level": 0, "start_step": 0, "end_step": 5, "wall_s": wall / 2},
                {"stage": 1, "kind": "residual", "level": 1, "start_step": 5, "end_step": 10, "wall_s": wall / 2}]
    atomic_write_json(run / "run.json", {
        "status": "finished", "env_id": "mlprl/ToyAttitude-v0", "env_family": "toy",
        "ladder": "default", "ladder_levels": [0, 1], "method": method, "seed": seed,
        "machine": {"host": "h", "cpu": "c", "cores": 2, "gpu": None}, "global_step": 10,
        "train_wall_s": wall, "lattice_updates": 1000, "stage_timeline": timeline,
        "cost_by_level": [
            {"level": 0, "label": "L0", "steps": 5, "sim_s": 1.0, "other_s": 2.0, "lattice_updates": 200},
            {"level": 1, "label": "L1", "steps": 5, "sim_s": 3.0, "other_s": 1.0, "lattice_updates": 800},
        ],
    })
    log = MetricsLog(run / "metrics.csv")
    log.log(0, 0.0, 0, 0, 0, {"stage/start": 0})
    log.log(5, wall / 2, 200, 0, 0, {"eval/avg_reward_per_step": reward - 1})
    log.log(5, wall / 2, 200, 1, 1, {"stage/start": 1})
    log.log(10, wall, 1000, 1, 1, {"eval/avg_reward_per_step": reward})
    log.close()
    return run


def test_fmt_stat() -> None:
    assert fmt_stat([1.0, 2.0, 3.0]) == "2.000 ± 2.484"
    assert fmt_stat([0.25]) == "0.250"
    assert fmt_stat([3.0], 1) == "3.0"
    assert fmt_stat([3.0], 1, integer=True) == "3"
    assert fmt_stat([None]) == "-"


def test_report_aggregates_seeds(tmp_path: Path) -> None:
    runs = [_fake_run(tmp_path, "progressive", s, r, 10.0 * (s + 1)) for s, r in enumerate((1.0, 2.0, 3.0))]
    runs.append(_fake_run(tmp_path, "sac", 0, -1.0, 50.0))
    report = write_report(runs, tmp_path / "rep", snapshot_task=None)
    text = report.read_text()
    assert "| progressive | 3 | 2.000 ± 2.484 | 0.0 ± 0.0 | 6.0 ± 0.0 | 0.50 ± 0.00 | 20.0 ± 24.8 |" in text
    assert "| sac | 1 | -1.000 | 0 | 6.0 | 0.50 | 50.0 | 1.00e+03 |" in text
    # Table III: step 1 has rewards 0, 1, 2 -> 1.000 ± 2.484
    assert "| Step 1 (base only) | 1.000 ± 2.484 |" in text
    # cost split: simulation 3 s of 4 s at L1 = 75%
    assert "| progressive | L1 | 5 | 3 | 1 | 75% | 600.00 | 8.000e+02 |" in text
    summary = read_json(tmp_path / "rep" / "summary.json")
    assert summary["table_ii"][0]["avg_reward_per_step"] == [1.0, 2.0, 3.0]
    # time to reach SAC's final periodic return (-1 at 50 s): every progressive seed's first
    # evaluation (reward - 1 = 0, 1, 2 at wall 5, 10, 15 s) already reaches it
    assert "R* = -1.000 average reward per step, reached after 50.0 s" in text
    rows = {r["run"]: r for r in summary["time_to_reference"]}
    prog = sorted((r for r in rows.values() if r["group"] == "progressive"), key=lambda r: r["wall_s"])
    assert [(r["step"], r["wall_s"]) for r in prog] == [(5, 5.0), (5, 10.0), (5, 15.0)]
    assert [round(r["saving"], 6) for r in prog] == [0.9, 0.8, 0.7]
    assert "| 5 | 5.0 | 2.000e+02 | 90.0% | 1.000 |" in text
    for fig in ("fig3_tasks.png", "fig4_curves.png", "cost_split.png"):
        assert (tmp_path / "rep" / fig).stat().st_size > 1000
