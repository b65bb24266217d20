"""Bring your own multi-level environment: a torque-driven pendulum held at a goal angle.

Levels (coarse -> fine) differ as a coarse and a fine simulation would: the same control interval
``control_dt`` is integrated with ``substeps`` semi-implicit Euler steps (1 = coarse, 10 = fine),
and the coarse level reads its angle sensor one control step late (``sensor_lag``). The policy
sees ``Dict(proprio=[sin, cos, omega], task=[goal, previous torque])``; ``info["angle"]`` plus a
``goal`` reset option turn on the Table II attitude metrics. Run from the repository root:

    python examples/custom_env.py                   # Python API, tiny budget
    mlprl train configs/custom-example.yaml         # the same env through the experiments CLI
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class LaggedPendulum(gym.Env):
    """Pendulum (theta = 0 hangs down) held at ``options["goal"]`` rad by a torque in [-1, 1]."""

    def __init__(self, substeps: int = 10, sensor_lag: int = 0, control_dt: float = 0.05):
        if substeps < 1 or sensor_lag < 0 or control_dt <= 0:
            raise ValueError("substeps must be >= 1, sensor_lag >= 0 and control_dt > 0")
        self.substeps, self.lag, self.dt = int(substeps), int(sensor_lag), float(control_dt)
        box = lambda n, b: spaces.Box(-b, b, (n,), np.float32)  # noqa: E731
        self.observation_space = spaces.Dict(proprio=box(3, 50.0), task=box(2, 4.0))
        self.action_space = box(1, 1.0)
        self.g_over_l, self.damping, self.torque_max = 9.81, 0.5, 15.0  # 1/s^2, 1/s, 1/s^2

    def _obs(self):
        th, om = self.history[0]  # the oldest kept sample = the lagged sensor reading
        prop = np.array([np.sin(th), np.cos(th), om], np.float32)
        return {"proprio": prop, "task": np.array([self.goal, self.u], np.float32)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.goal = float((options or {}).get("goal", self.np_random.uniform(-0.8, 0.8)))
        self.state = np.array([self.np_random.uniform(-0.1, 0.1), 0.0])
        self.history, self.u = [self.state.copy()] * (self.lag + 1), 0.0
        return self._obs(), {"angle": float(self.state[0]), "lattice_updates": 0}

    def step(self, action):
        self.u = float(np.clip(np.asarray(action).reshape(-1)[0], -1.0, 1.0))
        h = self.dt / self.substeps
        th, om = self.state
        for _ in range(self.substeps):  # semi-implicit Euler
            om += h * (-self.g_over_l * np.sin(th) - self.damping * om + self.torque_max * self.u)
            th += h * om
        self.state = np.array([th, om])
        self.history = [*self.history[1:], self.state.copy()]
        terms = {"angle_error": -float((th - self.goal) ** 2), "effort": -0.01 * self.u**2}
        info = {"angle": float(th), "reward_terms": terms, "lattice_updates": self.substeps}
        return self._obs(), sum(terms.values()), False, False, info


LEVELS = [{"substeps": 1, "sensor_lag": 1}, {"substeps": 10, "sensor_lag": 0}]
"""``gymnasium.make`` keyword arguments per level, coarse to fine."""

gym.register("examples/LaggedPendulum-v0", entry_point=LaggedPendulum, max_episode_steps=100)


def main(steps: int = 1500) -> None:
    """Progressive SAC on the two levels through the Python API, then one deterministic episode."""
    import torch

    from mlprl.envs.wrappers import HistoryWindow
    from mlprl.rl.api import MethodConfig, make_method
    from mlprl.rl.config import SACConfig

    def factory(kw):
        return lambda: HistoryWindow(gym.make("examples/LaggedPendulum-v0", **kw), length=8)

    torch.set_num_threads(1)  # small networks: one thread is fastest
    sac = SACConfig(batch_size=64, hidden_sizes=(64, 64), learning_starts=200)
    cfg = MethodConfig(sac=sac, level_steps=(steps, steps // 2), filter_steps=steps // 5)
    method = make_method("progressive", [factory(kw) for kw in LEVELS], cfg)
    method.train()
    env = factory(LEVELS[-1])()
    obs, _ = env.reset(seed=0, options={"goal": 0.5})
    for _ in range(100):
        obs, _, _, _, info = env.step(method.act(obs))
    print(f"{method.global_step} steps, {method.lattice_updates_total} substeps; "
          f"angle after 5 s: {info['angle']:.3f} rad (goal 0.5)")
    method.close()


if __name__ == "__main__":
    main()
