"""Smoke tests of the real ``mlprl`` entry point on the toy env with tiny budgets.

train -> files and counters of the run folder; eval -> the same numbers as the final evaluation
(deterministic policy, seeded resets); report -> tables and figures; render -> a GIF with one
frame per control step plus the reset frame; resume of a finished run changes nothing.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from mlprl.cli import app
from mlprl.experiments.runfolder import read_json, read_metrics

TINY = """\
method: progressive
seed: 1
env: {id: mlprl/ToyAttitude-v0, ladder: default, levels: [0, 1], max_episode_steps: 40}
sac: {batch_size: 16, hidden_sizes: [16, 16], learning_starts: 40, buffer_size: 5000}
schedule: {level_steps: [120, 80], filter_steps: 40}
train: {checkpoint_every_steps: 50, eval_every_steps: 100, eval_tasks: [2, 18], log_every_steps: 20}
"""


def _train(tmp: Path, extra: list[str]) -> Path:
    cfg = tmp / "tiny.yaml"
    cfg.write_text(TINY)
    out = tmp / "runs"
    result = CliRunner().invoke(app, ["train", str(cfg), "--out", str(out), "--quiet", *extra])
    assert result.exit_code == 0, result.output
    line = next(x for x in result.output.splitlines() if x.startswith("run folder: "))
    return Path(line[len("run folder: "):])


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("cli")
    return {
        "progressive": _train(tmp, []),
        "sac": _train(tmp, ["--set", "method=sac", "--set", "schedule.sac_steps=150"]),
    }


def test_train_writes_a_complete_run_folder(runs: dict[str, Path]) -> None:
    run = runs["progressive"]
    assert run.name.startswith("toy__progressive__1__")
    for name in ("config.yaml", "run.json", "metrics.csv", "stage_timeline.json", "eval/final.json"):
        assert (run / name).is_file(), name
    assert list((run / "tb").glob("events.out.tfevents.*"))
    info = read_json(run / "run.json")
    assert info["status"] == "finished"
    assert info["global_step"] == 120 + 40 + 80
    timeline = read_json(run / "stage_timeline.json")
    assert [(t["kind"], t["level"], t["start_step"], t["end_step"]) for t in timeline] == [
        ("base", 0, 0, 120), ("filter", 1, 120, 160), ("residual", 1, 160, 240)
    ]
    # lattice updates: 120 steps at 16 cells and 120 at 32 cells, each cells x sub-steps, exact,
    # plus the default gate after the residual stage (progressive.residual_gate_episodes: 10
    # deterministic episodes with and without the new module at level 1, counted as training)
    from mlprl.envs.toy import ToyAttitudeEnv

    per_step = [ToyAttitudeEnv(level=i).lattice_updates_per_step for i in (0, 1)]
    gate = timeline[2]["gate"]
    assert "gate" not in timeline[1] and gate["episodes"] == 10
    gate_steps, rest = divmod(gate["lattice_updates"], per_step[1])
    assert rest == 0 and gate_steps > 0
    assert info["lattice_updates"] == 120 * per_step[0] + (120 + gate_steps) * per_step[1]
    assert [c["lattice_updates"] for c in info["cost_by_level"]] == [
        120 * per_step[0], (120 + gate_steps) * per_step[1]
    ]
    assert [c["steps"] for c in info["cost_by_level"]] == [120, 120 + gate_steps]
    assert info["train_wall_s"] == pytest.approx(sum(t["wall_s"] for t in timeline))
    # periodic evaluation every 100 steps plus one at every stage end
    evals = read_metrics(run / "metrics.csv", ["eval/avg_reward_per_step"])
    assert [r["step"] for r in evals] == [100, 120, 160, 200, 240]
    walls = [r["wall_s"] for r in evals]
    assert walls == sorted(walls)
    # checkpoints: stage ends kept, the final one is the latest
    latest = read_json(run / "checkpoints" / "latest.json")
    assert latest["step"] == 240
    kept = sorted(p.name for p in (run / "checkpoints").glob("step-*"))
    assert {"step-000000120", "step-000000160", "step-000000240"} <= set(kept)


def test_final_evaluation_aggregates_its_tasks(runs: dict[str, Path]) -> None:
    final = read_json(runs["progressive"] / "eval" / "final.json")
    assert set(final["policies"]) == {"step1", "step2", "step3", "final"}
    tasks = final["policies"]["final"]["tasks"]
    assert len(tasks) == 21
    s = final["policies"]["final"]["summary"]
    assert s["avg_reward_per_step"] == pytest.approx(np.mean([t["avg_reward_per_step"] for t in tasks]))
    assert s["pre_exits"] == sum(t["pre_exit"] for t in tasks)
    assert s["success_ratio"] == pytest.approx(np.mean([t["success"] for t in tasks]))
    for t in tasks:
        assert t["steps"] == 40 or t["pre_exit"]
        assert t["avg_reward_per_step"] == pytest.approx(t["total_reward"] / t["steps"])
        assert sum(t["reward_terms"].values()) == pytest.approx(t["total_reward"], abs=1e-9)


def test_eval_reproduces_the_final_numbers(runs: dict[str, Path]) -> None:
    run = runs["progressive"]
    result = CliRunner().invoke(app, ["eval", str(run), "--json", "--no-variants"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output.strip().splitlines()[-1])
    final = read_json(run / "eval" / "final.json")
    assert data["policies"]["final"]["summary"] == final["policies"]["final"]["summary"]
    coarse = CliRunner().invoke(app, ["eval", str(run), "--level", "coarsest", "--no-variants"])
    assert coarse.exit_code == 0, coarse.output
    assert (run / "eval" / "step-000000240__L0__jfc21.json").is_file()
    bad = CliRunner().invoke(app, ["eval", str(run), "--checkpoint", "step-9"])
    assert bad.exit_code == 2 and "not found" in bad.output


def test_resume_of_a_finished_run_changes_nothing(runs: dict[str, Path]) -> None:
    run = runs["sac"]
    before = read_json(run / "run.json")
    result = CliRunner().invoke(app, ["train", "--resume", str(run), "--quiet", "--no-final-eval"])
    assert result.exit_code == 0, result.output
    after = read_json(run / "run.json")
    assert after["global_step"] == before["global_step"] == 150
    assert after["resumes"][-1]["step"] == 150


def test_report_tables_and_figures(runs: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "report"
    result = CliRunner().invoke(
        app, ["report", str(runs["progressive"]), str(runs["sac"]), "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    text = (out / "report.md").read_text()
    assert "| Method | seeds | Avg. reward per step | # Pre-exits |" in text
    assert "Step 2 (+filter)" in text and "Step 3 (+filter +residual)" in text
    assert "Trained on:" in text and "Cost split per level" in text
    for fig in ("fig1_snapshot.png", "fig3_tasks.png", "fig4_curves.png", "cost_split.png"):
        assert (out / fig).stat().st_size > 1000, fig
    summary = read_json(out / "summary.json")
    rows = {r["method"]: r for r in summary["table_ii"]}
    final = read_json(runs["sac"] / "eval" / "final.json")["policies"]["final"]["summary"]
    assert rows["sac"]["avg_reward_per_step"] == [final["avg_reward_per_step"]]
    assert rows["progressive"]["lattice_updates"] == [read_json(runs["progressive"] / "run.json")["lattice_updates"]]


def test_render_writes_one_frame_per_step(runs: dict[str, Path], tmp_path: Path) -> None:
    import imageio.v3 as iio

    gif = tmp_path / "episode.gif"
    result = CliRunner().invoke(app, ["render", str(runs["sac"]), "--task", "25", "--out", str(gif)])
    assert result.exit_code == 0, result.output
    steps = int(result.output.split(" steps")[0].split(", ")[-1])
    frames = iio.imread(gif, index=None)
    assert frames.shape[0] == steps + 1
    bad = CliRunner().invoke(app, ["render", str(runs["sac"]), "--task", "#99", "--out", str(gif)])
    assert bad.exit_code == 2 and "task index" in bad.output
