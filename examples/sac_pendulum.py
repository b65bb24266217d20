"""Train mlprl's SAC on Gymnasium's ``Pendulum-v1`` and report its deterministic evaluation return.

Usage::

    python examples/sac_pendulum.py --steps 20000 --seed 0 [--eval-every 1000 --curve-csv curve.csv]

Prints exactly one JSON line on stdout, ``{"steps": ..., "eval_return": ..., "wall_s": ...}``:
``eval_return`` is the mean undiscounted return of 10 episodes with the deterministic action
``tanh(mean)``, each on its own seeded evaluation environment; ``wall_s`` the wall time of the run
(training and evaluations). Progress goes to stderr. The field's reference for SAC on
Pendulum-v1 is about -150 to -160 at 20k steps (rl-baselines3-zoo, SAC with learning rate 1e-3);
a random policy scores about -1200.

The SAC hyper-parameters are the defaults of :class:`mlprl.rl.config.SACConfig` (batch 256,
learning rate 1e-3, 256x256, tau 0.005, gamma 0.99, automatic entropy tuning to -dim(A)),
with 1000 uniformly random warm-up steps. The policy acts in [-1, 1] and the action is scaled
to Pendulum's torque range [-2, 2] N m.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import replace

import gymnasium as gym
import numpy as np
import torch

from mlprl.rl.buffer import ReplayBuffer
from mlprl.rl.config import SACConfig
from mlprl.rl.sac import SAC

ENV_ID = "Pendulum-v1"
EVAL_SEED_OFFSET = 10_000
"""Evaluation episode ``i`` of a run with seed ``s`` resets with seed ``s + 10000 + i``."""


def evaluate(sac: SAC, episodes: int, seed: int) -> float:
    """Mean return of ``episodes`` deterministic episodes of Pendulum-v1."""
    env = gym.make(ENV_ID)
    scale = float(env.action_space.high[0])
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + EVAL_SEED_OFFSET + i)
        total, done = 0.0, False
        while not done:
            action = sac.act(obs, deterministic=True) * scale
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    return float(np.mean(returns))


def train(
    steps: int,
    seed: int,
    config: SACConfig | None = None,
    eval_every: int = 0,
    eval_episodes: int = 10,
    log: Callable[[str], None] | None = None,
) -> dict:
    """Train SAC for ``steps`` env steps; evaluate every ``eval_every`` steps and at the end.

    Returns ``{"steps", "eval_return", "wall_s", "curve"}`` where ``curve`` is a list of
    ``{"steps", "eval_return", "train_episode_return", "wall_s"}`` rows.
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    if eval_every < 0:
        raise ValueError(f"eval_every must be >= 0, got {eval_every}")
    if eval_episodes < 1:
        raise ValueError(f"eval_episodes must be >= 1, got {eval_episodes}")
    # 1000 random warm-up steps as in docs/sac-pendulum.md (the schema's default is 500)
    cfg = replace(config or SACConfig(learning_starts=1000, buffer_size=1_000_000), seed=seed)
    start = time.perf_counter()
    env = gym.make(ENV_ID)
    obs_dim = int(np.prod(env.observation_space.shape))
    action_dim = int(np.prod(env.action_space.shape))
    scale = float(env.action_space.high[0])
    sac = SAC(obs_dim, action_dim, cfg)
    buffer = ReplayBuffer(obs_dim, action_dim, capacity=min(cfg.buffer_size, steps), seed=seed)
    rng = np.random.default_rng(seed)

    curve: list[dict] = []
    obs, _ = env.reset(seed=seed)
    episode_return, last_episode_return = 0.0, float("nan")
    for t in range(1, steps + 1):
        if t <= cfg.learning_starts:
            action = rng.uniform(-1.0, 1.0, action_dim).astype(np.float32)
        else:
            action = sac.act(obs)
        next_obs, reward, terminated, truncated, _ = env.step(action * scale)
        buffer.add(obs, action, float(reward), next_obs, terminated)
        episode_return += float(reward)
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
            last_episode_return, episode_return = episode_return, 0.0
        if t > cfg.learning_starts and t % cfg.train_freq == 0:
            for _ in range(cfg.gradient_steps):
                sac.update(buffer.sample(cfg.batch_size, cfg.device))
        if (eval_every and t % eval_every == 0) or t == steps:
            row = {
                "steps": t,
                "eval_return": evaluate(sac, eval_episodes, seed),
                "train_episode_return": last_episode_return,
                "wall_s": time.perf_counter() - start,
            }
            curve.append(row)
            if log is not None:
                log(json.dumps(row))
    env.close()
    return {
        "steps": steps,
        "eval_return": curve[-1]["eval_return"],
        "wall_s": time.perf_counter() - start,
        "curve": curve,
    }


def plot_curve(curve: list[dict], path: str, title: str) -> None:
    """Evaluation return (and the last finished training episode's return) against env steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [row["steps"] for row in curve]
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=120)
    ax.plot(steps, [row["eval_return"] for row in curve], "o-", label="deterministic evaluation")
    ax.plot(
        steps, [row["train_episode_return"] for row in curve], ".--", label="last train episode"
    )
    ax.axhline(-200, color="grey", lw=0.8, ls=":", label="check: -200")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode return")
    ax.set_title(title)
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000, help="environment steps (>= 1)")
    parser.add_argument("--seed", type=int, default=0, help="seed of env, networks and buffer")
    parser.add_argument(
        "--eval-every", type=int, default=0, help="steps between evaluations (0: end only)"
    )
    parser.add_argument("--eval-episodes", type=int, default=10, help="episodes per evaluation")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument(
        "--curve-csv", default=None, help="write the learning curve to this CSV file"
    )
    parser.add_argument("--plot", default=None, help="write the learning curve to this PNG file")
    args = parser.parse_args(argv)
    if args.threads < 1:
        parser.error(f"--threads must be >= 1, got {args.threads}")
    torch.set_num_threads(args.threads)
    try:
        result = train(
            args.steps,
            args.seed,
            eval_every=args.eval_every,
            eval_episodes=args.eval_episodes,
            log=lambda line: print(line, file=sys.stderr, flush=True),
        )
    except ValueError as exc:
        parser.error(str(exc))
    if args.curve_csv:
        with open(args.curve_csv, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(result["curve"][0]))
            writer.writeheader()
            writer.writerows(result["curve"])
    if args.plot:
        plot_curve(result["curve"], args.plot, title=f"SAC on {ENV_ID}, seed {args.seed}")
    summary = {k: result[k] for k in ("steps", "eval_return", "wall_s")}
    summary["seed"] = args.seed
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
