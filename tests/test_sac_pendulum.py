"""SAC learns Gymnasium's Pendulum-v1 (a learning check), and the example's entry point works.

Reference: SAC on Pendulum-v1 reaches about -150 to -160 at 20k steps (rl-baselines3-zoo) and a
random policy about -1200; the full check (>= -200 within 20k steps, 256x256 networks) is the
example's run recorded in docs/sac-pendulum.md. Here a cheaper variant must clear -400 after
5000 steps: 64x64 networks, batch 128, 500 random warm-up steps, 5 deterministic evaluation
episodes. Measured with this setting (deterministic returns at 3000 / 4000 / 5000 steps):
seed 0: -1190 / -128, seed 1: -410 / -152, seed 2: -663 / -358 / -147, seed 3: -565 / -179 /
-145; seed 0, the one tested, passes at 5000. Learning sets in between 3000 and 4000 steps, so
5000 steps and a -400 bar leave room for seed-to-seed and platform variation, while a learner
that does not learn fails (random policy: about -1200).
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from mlprl.rl.config import SACConfig

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "sac_pendulum.py"


def load_example():
    spec = importlib.util.spec_from_file_location("sac_pendulum_example", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_sac_learns_pendulum_in_5000_steps():
    """Deterministic evaluation return >= -400 (mean of 5 episodes) after 5000 steps."""
    import torch

    example = load_example()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        cfg = SACConfig(hidden_sizes=(64, 64), batch_size=128, learning_starts=500)
        result = example.train(5000, seed=0, config=cfg, eval_episodes=5)
    finally:
        torch.set_num_threads(threads)
    assert result["steps"] == 5000
    assert result["eval_return"] >= -400.0, result["eval_return"]


@pytest.mark.timeout(120)
def test_example_prints_one_json_line():
    """``examples/sac_pendulum.py --steps N --seed S`` prints one JSON line with steps,
    eval_return (10 episodes, each between Pendulum's bounds -16.27 * 200 and 0) and wall_s."""
    out = subprocess.run(
        [sys.executable, str(EXAMPLE), "--steps", "300", "--seed", "3"],
        capture_output=True,
        text=True,
        check=True,
        timeout=110,
    )
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 1
    result = json.loads(lines[0])
    assert result["steps"] == 300 and result["seed"] == 3
    assert -16.3 * 200 <= result["eval_return"] <= 0.0
    assert result["wall_s"] > 0


def test_example_rejects_bad_steps():
    """A non-positive step budget is a usage error (exit code 2), not a traceback."""
    out = subprocess.run(
        [sys.executable, str(EXAMPLE), "--steps", "0"], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 2
    assert "steps" in out.stderr
