"""The bring-your-own-environment route (docs/custom-env.md) through the real ``mlprl`` entry point.

A user environment (the pendulum of ``examples/custom_env.py``) named by a ``module:Class`` entry
point or by a Gymnasium id registered outside mlprl trains progressively and is evaluated with a
tiny budget; bad env sections exit with code 2 and a one-line message naming the field. Also:
``Method.buffer_size`` and the packaged copy of the demo config.
"""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from typer.testing import CliRunner

from mlprl.cli import app
from mlprl.experiments.config import build_config
from mlprl.experiments.envs import make_env, plan_ladder, task_suite
from mlprl.experiments.runfolder import read_json

ROOT = Path(__file__).resolve().parents[1]

TINY = """\
method: progressive
seed: 2
env:
  id: examples.custom_env:LaggedPendulum
  level_kwargs: [{substeps: 1, sensor_lag: 1}, {substeps: 4, sensor_lag: 0}]
  max_episode_steps: 30
  tasks: [{options: {goal: -0.3}}, {options: {goal: 0.4}, label: up}]
sac: {batch_size: 16, hidden_sizes: [16, 16], learning_starts: 30, buffer_size: 2000}
schedule: {level_steps: [90, 60], filter_steps: 30}
train: {checkpoint_every_steps: 60, eval_every_steps: 60, log_every_steps: 30}
"""


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """One progressive run of the example env through ``mlprl train`` (run from the checkout)."""
    tmp = tmp_path_factory.mktemp("custom")
    cfg = tmp / "tiny.yaml"
    cfg.write_text(TINY)
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(ROOT)  # the entry point's module is imported relative to the current directory
        result = CliRunner().invoke(
            app, ["train", str(cfg), "--out", str(tmp / "runs"), "--quiet"]
        )
    assert result.exit_code == 0, result.output
    line = next(x for x in result.output.splitlines() if x.startswith("run folder: "))
    return Path(line[len("run folder: "):])


def test_generic_env_trains_and_evaluates_through_the_cli(trained: Path) -> None:
    """Exact counters: 90 base + 30 filter + 60 residual steps, plus the default gate's episodes
    after the residual stage (``progressive.residual_gate_episodes``); the lattice-update counter
    is the env's own cost report (1 substep per step at level 0, 4 at level 1, 0 at reset)."""
    assert trained.name.startswith("LaggedPendulum__progressive__2__")
    info = read_json(trained / "run.json")
    assert info["status"] == "finished"
    assert info["global_step"] == 90 + 30 + 60
    gate = read_json(trained / "stage_timeline.json")[2]["gate"]
    assert gate["episodes"] == 10 and gate["lattice_updates"] > 0
    assert gate["lattice_updates"] % 4 == 0  # whole steps at level 1
    assert info["lattice_updates"] == 90 * 1 + (30 + 60) * 4 + gate["lattice_updates"]
    assert info["level_kwargs"] == [
        {"substeps": 1, "sensor_lag": 1}, {"substeps": 4, "sensor_lag": 0}
    ]
    final = read_json(trained / "eval" / "final.json")
    assert final["suite"] == "tasks"
    tasks = final["policies"]["final"]["tasks"]
    assert [t["task"] for t in tasks] == ["-17°", "up"]
    # the env reports info["angle"] and every task has a goal: Table II attitude metrics apply
    assert all(t["steps"] == 30 and "stable_steps" in t for t in tasks)
    summary = final["policies"]["final"]["summary"]
    assert np.isfinite(summary["avg_reward_per_step"]) and summary["avg_reward_per_step"] < 0.0


def test_cli_eval_of_a_generic_run_repeats_the_final_numbers(trained: Path) -> None:
    """Deterministic policy and seeded resets: ``mlprl eval`` reproduces final.json exactly."""
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(ROOT)
        result = CliRunner().invoke(app, ["eval", str(trained), "--no-variants"])
    assert result.exit_code == 0, result.output
    final = read_json(trained / "eval" / "final.json")
    again = sorted((trained / "eval").glob("*__tasks.json"))
    assert again
    data = json.loads(again[-1].read_text())
    a = [t["total_reward"] for t in final["policies"]["final"]["tasks"]]
    b = [t["total_reward"] for t in data["policies"]["final"]["tasks"]]
    assert a == b


class _NoGoalEnv(gym.Env):
    """Conventional spaces, no ``info["angle"]``, no lattice counter: generic metrics only."""

    def __init__(self, gain: float = 1.0) -> None:
        self.gain = gain
        self.observation_space = gym.spaces.Dict(
            proprio=gym.spaces.Box(-10, 10, (2,), np.float32),
            task=gym.spaces.Box(-10, 10, (1,), np.float32),
        )
        self.action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

    def _obs(self):
        return {"proprio": np.array([self.x, 0.0], np.float32), "task": np.zeros(1, np.float32)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = float((options or {}).get("x0", 1.0))
        return self._obs(), {}

    def step(self, action):
        self.x = float(np.clip(self.x + self.gain * float(action[0]), -10, 10))
        return self._obs(), -abs(self.x), False, False, {}


def test_registered_id_without_angle_uses_generic_metrics(tmp_path: Path) -> None:
    """A Gymnasium id registered outside mlprl: kind ``generic``, lattice updates count 0, the
    zero action keeps x = x0 so each step's reward is exactly -|x0|."""
    if "tests/NoGoal-v0" not in gym.registry:
        gym.register("tests/NoGoal-v0", entry_point=_NoGoalEnv, max_episode_steps=5)
    cfg = build_config({"env": {"id": "tests/NoGoal-v0", "level_kwargs": [{"gain": 2.0}, {}],
                                "tasks": [{"options": {"x0": 3.0}}]}})
    plan = plan_ladder(cfg.env)
    assert plan.family.kind == "generic" and plan.ladder == "custom"
    assert cfg.eval.suite == "tasks" and cfg.train.eval_tasks == [0]
    tasks = task_suite(cfg.env, cfg.eval.suite)
    assert [(t.label, t.options, t.goal_rad) for t in tasks] == [("x0=3.0", {"x0": 3.0}, None)]
    from mlprl.experiments.evaluate import evaluate_policy

    env = make_env(plan, 1, cfg.env)
    res = evaluate_policy(env, lambda obs: np.zeros(1), tasks, cfg.eval, plan.family.kind)
    env.close()
    (task,) = res["tasks"]
    assert task["steps"] == 5 and task["total_reward"] == -15.0 and task["lattice_updates"] == 0


BAD = [
    ("id: CartPole-v1\n  level_kwargs: [{}]", "config field 'env.id'", "observation_space"),
    ("id: nosuch/Env-v0\n  level_kwargs: [{}]", "config field 'env.id'", "unknown environment"),
    ("id: examples.custom_env:NoSuchClass\n  level_kwargs: [{}]", "config field 'env.id'",
     "NoSuchClass"),
    ("id: examples.custom_env:LaggedPendulum\n  level_kwargs: []",
     "config field 'env.level_kwargs'", "at least one level"),
    ("id: examples.custom_env:LaggedPendulum\n  level_kwargs: [{bogus: 1}]\n"
     "  max_episode_steps: 10", "config field 'env.level_kwargs'", "bogus"),
    ("id: examples.custom_env:LaggedPendulum\n  level_kwargs: [{}]",
     "config field 'env.max_episode_steps'", "horizon"),
    ("id: examples.custom_env:LaggedPendulum", "config field 'env.level_kwargs'", "not a built-in"),
]


@pytest.mark.parametrize(("env", "field", "what"), BAD)
def test_bad_env_config_exits_2_naming_the_field(
    tmp_path: Path, env: str, field: str, what: str
) -> None:
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(f"method: progressive\nenv:\n  {env}\n")
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(ROOT)
        result = CliRunner().invoke(app, ["train", str(cfg), "--out", str(tmp_path / "runs")])
    assert result.exit_code == 2, result.output
    assert field in result.output and what in result.output, result.output
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


def test_buffer_size_counts_the_replay_buffer() -> None:
    """``Method.buffer_size`` equals ``method.buffer.size`` (exact count of stored transitions)."""
    from mlprl.envs.wrappers import HistoryWindow
    from mlprl.rl.api import MethodConfig, make_method
    from mlprl.rl.config import SACConfig

    if "tests/NoGoal-v0" not in gym.registry:
        gym.register("tests/NoGoal-v0", entry_point=_NoGoalEnv, max_episode_steps=5)
    sac = SACConfig(batch_size=8, hidden_sizes=(8,), learning_starts=10, buffer_size=100)
    method = make_method(
        "sac", [lambda: HistoryWindow(gym.make("tests/NoGoal-v0"), 2)],
        MethodConfig(sac=sac, level_steps=(12,), filter_steps=0),
    )
    assert method.buffer_size == 0
    method.train()
    assert method.buffer_size == method.buffer.size == 12
    method.close()


def test_packaged_demo_config_equals_the_checkout_copy() -> None:
    """``mlprl demo`` without --config reads the packaged default; it must be configs/demo.yaml."""
    from importlib.resources import files

    packaged = files("mlprl.experiments").joinpath("defaults/demo.yaml").read_text()
    assert packaged == (ROOT / "configs" / "demo.yaml").read_text()


def test_demo_falls_back_to_the_packaged_config(monkeypatch, tmp_path: Path) -> None:
    """Without a source checkout (no configs/demo.yaml) the demo loads the packaged copy."""
    from mlprl.experiments import demo

    monkeypatch.setattr(demo, "default_demo_file", lambda: tmp_path / "missing.yaml")
    text, where = demo.default_demo_text()
    assert where.endswith("defaults/demo.yaml")
    settings, cfg = demo.load_demo(None, [])
    assert text == (ROOT / "configs" / "demo.yaml").read_text()
    assert (cfg.env.id, cfg.env.ladder, settings.methods) == (
        "mlprl/JetFlowControl-v0", "cpu", ["progressive", "sac", "pid"]
    )
