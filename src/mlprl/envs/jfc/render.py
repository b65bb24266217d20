"""Pictures of the jet task: velocity-magnitude frames (blue to red) with the box and jet, and GIFs.

A frame is an RGB ``uint8`` image with x to the right and y up (the domain is 1 m wide and 2 m
tall, so frames are portrait). The speed |u| is colour-mapped with matplotlib's ``jet`` map
(blue = still air, red = ``speed_max_m_s``, the maximum jet speed by default); solid box nodes
are grey, nozzle nodes black, and the jet is drawn as a white arrow from the nozzle exit whose
length grows with the jet speed (0.25 m at full speed), like the paper's Fig. 1.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

TARGET_WIDTH_PX = 256
"""Frames of grids narrower than this are enlarged by an integer factor to at least this width."""
MAX_WIDTH_PX = 512
"""Frames of wider grids are subsampled by an integer stride to at most about this width."""
BOX_RGB = np.array([150, 150, 150], dtype=np.uint8)
NOZZLE_RGB = np.array([0, 0, 0], dtype=np.uint8)
JET_RGB = np.array([255, 255, 255], dtype=np.uint8)
JET_ARROW_M = 0.25
"""Drawn jet length at full speed (m)."""


def _colormap_lut() -> np.ndarray:
    from matplotlib import colormaps

    return (colormaps["jet"](np.linspace(0.0, 1.0, 256))[:, :3] * 255).astype(np.uint8)


def render_frame(
    speed_m_s: np.ndarray,
    solid: np.ndarray,
    nozzle: np.ndarray,
    dx_m: float,
    jet_origin_m: tuple[float, float],
    jet_direction_rad: float,
    jet_fraction: float,
    speed_max_m_s: float,
) -> np.ndarray:
    """One RGB frame (H, W, 3) uint8 from fields of shape (nx, ny).

    Args:
        speed_m_s: velocity magnitude per node.
        solid, nozzle: bool masks of box and nozzle nodes.
        dx_m: cell size.
        jet_origin_m: nozzle exit (x, y) in metres from the domain's lower-left corner.
        jet_direction_rad: jet direction in the global frame (counter-clockwise from +x).
        jet_fraction: jet speed / maximum jet speed in [0, 1] (0 draws no arrow).
        speed_max_m_s: speed mapped to red.
    """
    nx, ny = speed_m_s.shape
    if solid.shape != (nx, ny) or nozzle.shape != (nx, ny):
        raise ValueError("speed_m_s, solid and nozzle must have the same shape (nx, ny)")
    if not speed_max_m_s > 0:
        raise ValueError(f"speed_max_m_s must be > 0, got {speed_max_m_s!r}")
    level = np.nan_to_num(speed_m_s / speed_max_m_s, nan=1.0, posinf=1.0, neginf=0.0)
    idx = np.clip((level * 255.0).astype(np.int64), 0, 255)
    rgb = _colormap_lut()[idx]  # (nx, ny, 3)
    rgb[solid] = BOX_RGB
    rgb[nozzle] = NOZZLE_RGB
    image = np.ascontiguousarray(rgb.transpose(1, 0, 2)[::-1])  # rows = y from the top
    stride = max(1, math.ceil(nx / MAX_WIDTH_PX))
    scale = max(1, TARGET_WIDTH_PX // nx) if stride == 1 else 1
    if stride > 1:
        image = np.ascontiguousarray(image[::stride, ::stride])
    if scale > 1:
        image = np.repeat(np.repeat(image, scale, axis=0), scale, axis=1)
    px_per_m = scale / (dx_m * stride)
    if jet_fraction > 0:
        _draw_arrow(image, jet_origin_m, jet_direction_rad, jet_fraction * JET_ARROW_M, px_per_m)
    return image


def _draw_arrow(
    image: np.ndarray,
    origin_m: tuple[float, float],
    direction: float,
    length_m: float,
    px_per_m: float,
) -> None:
    height, width = image.shape[:2]
    thick = max(1, int(round(0.006 * px_per_m)))

    def segment(x0: float, y0: float, x1: float, y1: float) -> None:
        n = max(2, int(math.hypot(x1 - x0, y1 - y0) * px_per_m) + 1)
        xs = np.linspace(x0, x1, n) * px_per_m
        ys = height - 1 - np.linspace(y0, y1, n) * px_per_m
        for di in range(-thick, thick + 1):
            for dj in range(-thick, thick + 1):
                cols = np.clip(np.round(xs).astype(np.int64) + dj, 0, width - 1)
                rows = np.clip(np.round(ys).astype(np.int64) + di, 0, height - 1)
                image[rows, cols] = JET_RGB

    x0, y0 = origin_m
    x1, y1 = x0 + length_m * math.cos(direction), y0 + length_m * math.sin(direction)
    segment(x0, y0, x1, y1)
    head = 0.3 * length_m
    for side in (+1.0, -1.0):
        back = direction + math.pi - side * math.radians(25.0)
        segment(x1, y1, x1 + head * math.cos(back), y1 + head * math.sin(back))


def write_gif(frames: list[np.ndarray], path: str | Path, fps: float = 20.0) -> Path:
    """Write RGB frames to an animated GIF (looping) with imageio; returns the path."""
    import imageio.v3 as iio

    if not frames:
        raise ValueError("frames must be a non-empty list of images")
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, np.stack(frames), duration=1000.0 / fps, loop=0)
    return path


def write_episode_gif(
    env: Any,
    path: str | Path,
    policy: Callable[[Any], np.ndarray] | None = None,
    goal: float | None = None,
    seed: int | None = None,
    max_steps: int = 200,
    fps: float = 20.0,
) -> dict[str, Any]:
    """Run one episode of a ``render_mode="rgb_array"`` JFC env and write it as a GIF.

    Args:
        env: the env (possibly wrapped), created with ``render_mode="rgb_array"``.
        path: output ``.gif`` file.
        policy: observation -> action; ``None`` holds the jet off.
        goal: goal angle (rad) passed as ``reset(options={"goal": goal})``; ``None`` draws one.
        seed: reset seed.
        max_steps: largest number of control steps recorded.
        fps: frames per second of the GIF (one frame per control step).

    Returns:
        dict with ``path``, ``steps``, ``return`` and the final ``angle`` (rad).
    """
    options = None if goal is None else {"goal": float(goal)}
    obs, info = env.reset(seed=seed, options=options)
    frames = [env.render()]
    total, steps, angle = 0.0, 0, info.get("angle", 0.0)
    for _ in range(int(max_steps)):
        action = (
            np.array([0.0, -1.0], dtype=np.float32) if policy is None else policy(obs)
        )
        obs, reward, terminated, truncated, info = env.step(action)
        frames.append(env.render())
        total += float(reward)
        steps += 1
        angle = info.get("angle", angle)
        if terminated or truncated:
            break
    out = write_gif(frames, path, fps=fps)
    return {"path": str(out), "steps": steps, "return": total, "angle": float(angle)}
