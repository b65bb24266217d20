"""Top-view picture of the fish environment: fish outline, target, trail and a vorticity slice."""

from __future__ import annotations

import numpy as np

__all__ = ["fish_outline_xy", "render_top_view", "vorticity_z"]


def vorticity_z(uv: np.ndarray, dx_m: float) -> np.ndarray:
    """Vertical vorticity ``dv/dx - du/dy`` (1/s) of an in-plane velocity ``(2, nx, ny)`` (m/s)."""
    return np.gradient(uv[1], dx_m, axis=0) - np.gradient(uv[0], dx_m, axis=1)


def fish_outline_xy(env, n: int = 40) -> np.ndarray:
    """Closed polygon ``(2n + 1, 2)`` of the fish's widest outline in the world plane, m."""
    from mlprl.bodies.fish import section_semi_axes

    sk = env.skeleton
    s = np.linspace(0.0, sk.body_length_m, n)
    half_w, _ = section_semi_axes(sk, s)
    starts = sk.link_start_m
    k = np.clip(np.searchsorted(starts, s, side="right") - 1, 0, len(sk.links) - 1)
    d = env.data
    ids = env.body_ids[k]
    xpos = d.xpos[ids]
    rot = d.xmat[ids].reshape(-1, 3, 3)
    local_x = -(s - starts[k])
    centre = xpos + rot[:, :, 0] * local_x[:, None]
    side = rot[:, :, 1]
    left = centre + side * half_w[:, None]
    right = centre - side * half_w[:, None]
    poly = np.concatenate([left[:, :2], right[::-1, :2], left[:1, :2]])
    return poly


def render_top_view(env, size_px: int = 480) -> np.ndarray:
    """RGB ``(size_px, size_px, 3)`` uint8 top view (vorticity slice at LBM levels)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(size_px / 100, size_px / 100), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.08, 0.08, 0.88, 0.86))
    head = env.head_position_m
    if env.coupling is not None:
        uv, extent = env.coupling.velocity_slice_m_s()
        om = vorticity_z(uv, env.coupling.dx_m)
        lim = max(float(np.percentile(np.abs(om), 99)), 1e-3)
        ax.imshow(om.T, origin="lower", extent=extent, cmap="RdBu_r", vmin=-lim, vmax=lim)
        x0, x1, y0, y1 = extent
    else:
        x0, x1, y0, y1 = head[0] - 0.6, head[0] + 0.6, head[1] - 0.6, head[1] + 0.6
    poly = fish_outline_xy(env)
    ax.fill(poly[:, 0], poly[:, 1], color="0.25", alpha=0.9)
    trail = np.asarray(env._trail)
    if len(trail) > 1:
        ax.plot(trail[:, 0], trail[:, 1], color="tab:orange", lw=1)
    tx, ty = env.target_m
    ax.plot([tx], [ty], marker="*", color="gold", ms=14, mec="k")
    ax.set_xlim(min(x0, tx - 0.1), max(x1, tx + 0.1))
    ax.set_ylim(min(y0, ty - 0.1), max(y1, ty + 0.1))
    ax.set_aspect("equal")
    ax.set_title(f"{env.level_config.name}  t = {env.data.time:.1f} s", fontsize=9)
    ax.tick_params(labelsize=7)
    canvas.draw()
    img = np.asarray(canvas.buffer_rgba())[:, :, :3].copy()
    return img
