"""Damaged checkpoints are detected by their checksums and resume falls back past them.

A short toy run (checkpoints at steps 0, 40, 80 and the final one at 120) is damaged in one way
per case: bytes flipped in a torch file, a torch file cut short, the replay buffer cut short, the
manifest deleted, a number changed inside the manifest (still valid JSON), ``runner.json``
altered. ``mlprl train --resume`` must print one warning naming the damaged checkpoint, resume
from the previous good one, rename the damaged one ``damaged-*`` and finish. With no good
checkpoint left it exits 2 with one line. Checkpoints written before checksums existed still load
(``tests/test_checkpoint_compat.py`` evaluates them; here they pass the integrity check).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mlprl.cli import app
from mlprl.experiments.config import load_config
from mlprl.experiments.runfolder import CheckpointStore, read_json
from mlprl.experiments.runner import TrainingRun
from mlprl.rl.checkpoint import DamagedCheckpoint, verify_checkpoint

CONFIG = """\
method: sac
env: {id: mlprl/ToyAttitude-v0, ladder: default, levels: [0], max_episode_steps: 30}
sac: {batch_size: 8, hidden_sizes: [8, 8], learning_starts: 20, buffer_size: 500}
schedule: {level_steps: [120]}
train: {checkpoint_every_steps: 40, keep_checkpoints: 3, eval_every_steps: 0, eval_tasks: [10],
        log_every_steps: 10}
"""
FINAL = "step-000000120"
PREVIOUS = "step-000000080"
V0 = Path(__file__).parent / "data" / "checkpoint_v0" / "run_toy_sac"


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("damage")
    cfg = root / "c.yaml"
    cfg.write_text(CONFIG)
    run = TrainingRun.create(load_config(cfg), root / "runs", quiet=True)
    run.run(final_eval=False)
    return run.run_dir


def _flip(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x5A
    path.write_bytes(bytes(data))


def _cut(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _manifest_number(path: Path) -> None:
    data = json.loads(path.read_text())
    data["counters"]["global_step"] += 1  # still valid JSON, now lying
    path.write_text(json.dumps(data, indent=2, sort_keys=True))


def _runner_number(path: Path) -> None:
    data = json.loads(path.read_text())
    data["episodes"] += 1
    path.write_text(json.dumps(data))


DAMAGE = {
    "torch file bytes flipped": ("method/learner.pt", _flip, "learner.pt does not match its sha256"),
    "torch file cut short": ("method/learner.pt", _cut, "learner.pt does not match its sha256"),
    "buffer cut short": ("method/buffer.npz", _cut, "buffer.npz does not match its sha256"),
    "manifest missing": ("method/manifest.json", Path.unlink, "method/manifest.json is missing"),
    "manifest altered": ("method/manifest.json", _manifest_number,
                         "method/manifest.json does not match its sha256 in runner.json"),
    "runner.json altered": ("runner.json", _runner_number, "runner.json does not match its checksum"),
}


@pytest.mark.parametrize("kind", list(DAMAGE))
def test_resume_falls_back_past_a_damaged_latest_checkpoint(kind: str, trained: Path, tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    shutil.copytree(trained, run_dir)
    rel, damage, reason = DAMAGE[kind]
    damage(run_dir / "checkpoints" / FINAL / rel)

    result = CliRunner().invoke(app, ["train", "--resume", str(run_dir), "--quiet", "--no-final-eval"])
    assert result.exit_code == 0, result.output
    warnings = [line for line in result.output.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1, result.output
    assert FINAL in warnings[0] and reason in warnings[0] and f"resuming from {PREVIOUS}" in warnings[0]
    info = read_json(run_dir / "run.json")
    assert info["resumes"][-1]["step"] == 80 and info["resumes"][-1]["damaged"] == [FINAL]
    assert info["status"] == "finished" and info["global_step"] == 120
    assert (run_dir / "checkpoints" / f"damaged-{FINAL}").is_dir()
    store = CheckpointStore(run_dir / "checkpoints")
    good, bad = store.newest_good()
    assert good is not None and good.path.name == FINAL and not bad  # rewritten, good again


def test_no_good_checkpoint_exits_2_with_one_line(trained: Path, tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    shutil.copytree(trained, run_dir)
    names = sorted(p.name for p in (run_dir / "checkpoints").glob("step-*"))
    assert len(names) >= 3
    for name in names:
        _flip(run_dir / "checkpoints" / name / "method" / "learner.pt")
    result = CliRunner().invoke(app, ["train", "--resume", str(run_dir), "--quiet"])
    assert result.exit_code == 2, result.output
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "has no good checkpoint to resume from" in errors[0], result.output
    assert all(name in errors[0] for name in names)
    assert isinstance(result.exception, SystemExit)


def test_checksums_are_written_and_checked(trained: Path) -> None:
    method = trained / "checkpoints" / FINAL / "method"
    manifest = read_json(method / "manifest.json")
    assert set(manifest["checksums"]) == {"learner.pt", "torch_rng.pt", "buffer.npz"}
    assert verify_checkpoint(method) == manifest
    assert "manifest_sha256" in read_json(method.parent / "runner.json")


def test_old_checkpoints_without_checksums_pass(tmp_path: Path) -> None:
    run_dir = tmp_path / "v0"
    shutil.copytree(V0, run_dir)
    store = CheckpointStore(run_dir / "checkpoints")
    info, bad = store.newest_good()
    assert info is not None and not bad
    assert "checksums" not in read_json(info.path / "method" / "manifest.json")
    # damage the checksums cannot see is still caught when the old checkpoint is loaded
    _cut(info.path / "method" / "learner.pt")
    result = CliRunner().invoke(app, ["train", "--resume", str(run_dir), "--quiet"])
    assert result.exit_code == 2, result.output
    assert "warning: checkpoint step-000000600 is damaged" in result.output
    with pytest.raises(DamagedCheckpoint):
        verify_checkpoint(tmp_path)  # no manifest at all
