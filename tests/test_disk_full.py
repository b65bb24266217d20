"""A checkpoint write that fails (disk full, no permission, file too large) stops the run cleanly.

The previous checkpoint stays intact, the run ends with status ``failed``, one error line that
says how to resume and exit code 3; resuming once the disk is fine again finishes the run.
Tested with a real file-size limit (``RLIMIT_FSIZE`` in a subprocess, SIGXFSZ ignored, so writes
past it fail with EFBIG) and, in-process, with a buffer write that raises ENOSPC or EACCES. The
real disk is never filled.
"""

from __future__ import annotations

import errno
import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mlprl.cli import app
from mlprl.experiments.config import load_config
from mlprl.experiments.runfolder import CheckpointStore, read_json
from mlprl.experiments.runner import TrainingRun, open_run_checkpoint
from mlprl.rl import checkpoint

CONFIG = """\
method: sac
env: {id: mlprl/ToyAttitude-v0, ladder: default, levels: [0], max_episode_steps: 30}
sac: {batch_size: 8, hidden_sizes: [8, 8], learning_starts: 20, buffer_size: 1000}
schedule: {level_steps: [500]}
train: {checkpoint_every_steps: 100, keep_checkpoints: 2, eval_every_steps: 0, eval_tasks: [10],
        log_every_steps: 100}
"""
LIMIT = 60_000
"""Bytes per file: the replay buffer (about 180 bytes per transition) outgrows it between the
checkpoints at steps 300 and 400; every other file stays below (the learner's state with its
Adam moments is about 35 kB)."""


def _limit() -> None:
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT, LIMIT))


def _intact(run_dir: Path) -> int:
    """Step of the newest checkpoint after checking that every checkpoint is good and loads."""
    store = CheckpointStore(run_dir / "checkpoints")
    assert not list((run_dir / "checkpoints").glob(".tmp-*"))
    infos = store.list()
    assert infos
    for info in infos:
        assert store.check(info) is None, info
        _, _, method = open_run_checkpoint(run_dir, info.path.name)
        assert method.global_step == info.step
        method.close()
    return infos[-1].step


def test_file_size_limit_stops_the_run_with_a_resume_hint(tmp_path: Path) -> None:
    cfg = tmp_path / "c.yaml"
    cfg.write_text(CONFIG)
    out = tmp_path / "runs"
    proc = subprocess.run(
        [sys.executable, "-m", "mlprl.cli", "train", str(cfg), "--out", str(out), "--quiet",
         "--no-final-eval"],
        preexec_fn=_limit, capture_output=True, text=True, timeout=300,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert proc.returncode == 3, proc.stderr
    assert "Traceback" not in proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, proc.stderr
    (run_dir,) = out.iterdir()
    assert "File too large" in errors[0]
    assert f"mlprl train --resume {run_dir}" in errors[0]
    assert "buffer.npz" in errors[0]
    info = read_json(run_dir / "run.json")
    assert info["status"] == "failed" and "File too large" in info["failure"]
    step = _intact(run_dir)
    assert step == 300 and f"step-{step:09d} (step {step})" in errors[0]

    result = CliRunner().invoke(app, ["train", "--resume", str(run_dir), "--quiet", "--no-final-eval"])
    assert result.exit_code == 0, result.output
    info = read_json(run_dir / "run.json")
    assert info["status"] == "finished" and info["global_step"] == 500
    assert info["resumes"][-1]["step"] == 300


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EACCES], ids=["ENOSPC", "EACCES"])
def test_failed_buffer_write_keeps_previous_checkpoint(code: int, tmp_path: Path, monkeypatch) -> None:
    cfg = tmp_path / "c.yaml"
    cfg.write_text(CONFIG.replace("[500]", "[120]").replace("every_steps: 100", "every_steps: 50"))
    run = TrainingRun.create(load_config(cfg), tmp_path / "runs", quiet=True)
    real = checkpoint._write_bytes
    calls = {"n": 0}

    def write_bytes(path, data):
        calls["n"] += path.name == "buffer.npz"
        if calls["n"] == 2:  # step 0 was written by create, 50 here; the one at 100 fails
            raise OSError(code, os.strerror(code), str(path))
        return real(path, data)

    monkeypatch.setattr(checkpoint, "_write_bytes", write_bytes)
    info = run.run(final_eval=False)
    assert info["status"] == "failed"
    assert os.strerror(code) in run.failure and f"mlprl train --resume {run.run_dir}" in run.failure
    assert "step-000000050 (step 50)" in run.failure
    assert read_json(run.run_dir / "run.json")["status"] == "failed"
    monkeypatch.setattr(checkpoint, "_write_bytes", real)
    assert _intact(run.run_dir) == 50
    again = TrainingRun.resume(run.run_dir, quiet=True)
    assert again.run(final_eval=False)["status"] == "finished"
