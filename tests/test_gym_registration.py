"""Gymnasium registration of the mlprl ids: cheap, idempotent, reachable from a fresh interpreter.

Each check runs in a fresh interpreter (``subprocess``) so that nothing this test session has
imported already (``mlprl.envs``, numba, torch) hides a missing registration or a heavy import.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from mlprl.envs.registration import ENV_SPECS


def _run(code: str) -> str:
    """Run ``code`` in a fresh interpreter with warnings as errors; return its stdout."""
    proc = subprocess.run(
        [sys.executable, "-W", "error", "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_registration_imports_nothing_heavy() -> None:
    out = _run(
        """
        import sys
        import gymnasium as gym
        import mlprl.envs
        heavy = sorted(m for m in ("numba", "torch", "mujoco") if m in sys.modules)
        assert not heavy, heavy
        print(sorted(i for i in gym.registry if i.startswith("mlprl/")))
        """
    )
    assert out.strip() == str(sorted(ENV_SPECS))


def test_registration_is_idempotent_and_keeps_string_entry_points() -> None:
    _run(
        """
        import importlib
        import gymnasium as gym
        import mlprl.envs
        from mlprl.envs import registration
        registration.register_envs()
        importlib.reload(mlprl.envs)
        for env_id, kwargs in registration.ENV_SPECS.items():
            spec = gym.spec(env_id)
            assert isinstance(spec.entry_point, str), spec
            assert spec.entry_point == kwargs["entry_point"], spec
            assert spec.max_episode_steps == kwargs["max_episode_steps"], spec
        """
    )


def test_module_prefixed_id_needs_no_import() -> None:
    """``gymnasium.make("mlprl.envs:<id>")`` imports the registering module itself."""
    _run(
        """
        import gymnasium as gym
        env = gym.make("mlprl.envs:mlprl/JetFlowControl-v0", grid=(32, 64))
        env.reset(seed=0)
        env.step(env.action_space.sample())
        env.close()
        """
    )


def test_make_vec() -> None:
    _run(
        """
        import gymnasium as gym
        envs = gym.make_vec("mlprl.envs:mlprl/ToyAttitude-v0", num_envs=2)
        obs, _ = envs.reset(seed=0)
        envs.step(envs.action_space.sample())
        envs.close()
        """
    )


def test_bare_id_after_importing_mlprl_envs() -> None:
    _run(
        """
        import gymnasium as gym
        import mlprl.envs
        gym.make("mlprl/ToyAttitude-v0").reset(seed=0)
        """
    )


def test_stable_baselines3_make_vec_env() -> None:
    pytest.importorskip("stable_baselines3")
    _run(
        """
        from stable_baselines3.common.env_util import make_vec_env
        venv = make_vec_env(
            "mlprl.envs:mlprl/JetFlowControl-v0", n_envs=1, seed=0,
            env_kwargs=dict(grid=(32, 64)),
        )
        venv.reset()
        venv.close()
        """
    )
