"""Open-loop swimming at the finest cpu resolution (50 cells/m), in a cheaper set-up for CI.

The full check (docs/fish.md, ``mlprl.bench.env_fish.compare_levels``) runs the tail-beat gait
(:func:`mlprl.envs.fish.gaits.tail_beat`: square-wave torques at 2.5 Hz, profile
(-0.5, 0.5, 1, 1) x 2 N m) for 5 s in the cpu ladder's 1.2 m x 1.2 m x 0.4 m fluid window and
measures the mean speed over seconds 2 to 5. That costs about a minute of CPU, so CI runs the same
resolution and gait in a smaller 0.8 m x 0.8 m x 0.32 m window (2.8x fewer cells) for 3 s.
Reference value (measured, docs/fish.md): in the small window the fish covers 0.168 m forward
between t = 1 s and t = 3 s; the threshold 0.12 m (0.18 body lengths per second) leaves a margin
for round-off and kernel changes while failing if the fish stops swimming (a non-swimming gait
moves it less than 0.03 m). The mirrored gait's mirror image is tested in test_fish_env.py at the
coarse level.
"""

import dataclasses

import numpy as np

from mlprl.envs.fish.env import FishCruisingEnv
from mlprl.envs.fish.gaits import tail_beat
from mlprl.envs.fish.ladders import get_ladder


def test_tail_beat_swims_forward_at_50_cells_per_m():
    level = dataclasses.replace(get_ladder("cpu")[1], name="small50", window_m=(0.8, 0.8, 0.32))
    env = FishCruisingEnv(level_config=level)
    env.reset(seed=0)
    xy = []
    for k in range(15):
        _, _, terminated, _, info = env.step(tail_beat(k))
        assert not info["diverged"] and not terminated
        xy.append(env.head_position_m.copy())
    forward = xy[14][0] - xy[4][0]
    lateral = abs(xy[14][1] - xy[4][1])
    print(f"forward 1-3 s: {forward:.4f} m, lateral {lateral:.4f} m")
    assert forward > 0.12
    assert lateral < 0.5 * forward
    assert np.all(np.isfinite(env.data.qpos))
