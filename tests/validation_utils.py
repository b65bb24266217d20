"""Solver-independent helpers for the physical validation tests.

Reference data loaders, analytic solutions and signal post-processing. Nothing here touches the
LBM solver, so each helper can be checked on its own (see ``test_validation_utils`` cases in the
validation test files).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

DATA_DIR = Path(__file__).parent / "data"


def load_ghia_table(component: str) -> dict[str, np.ndarray]:
    """Ghia, Ghia & Shin (1982) centre-line table as a dict of columns.

    Args:
        component: ``"u"`` (Table I, u along x = 0.5, keys ``y, u_re100, u_re1000``) or
            ``"v"`` (Table II, v along y = 0.5, keys ``x, v_re100, v_re1000``).
    """
    if component not in ("u", "v"):
        raise ValueError(f"component must be 'u' or 'v', got {component!r}")
    path = DATA_DIR / f"ghia1982_cavity_{component}.csv"
    with path.open() as fh:
        rows = [line for line in fh if not line.startswith("#")]
    reader = csv.DictReader(rows)
    columns: dict[str, list[float]] = {}
    for row in reader:
        for key, value in row.items():
            columns.setdefault(key, []).append(float(value))
    return {key: np.asarray(values) for key, values in columns.items()}


def max_profile_deviation(
    position: np.ndarray, value: np.ndarray, ref_position: np.ndarray, ref_value: np.ndarray
) -> float:
    """Largest |value - ref| at the reference positions, the profile interpolated by a cubic spline.

    ``position`` must be increasing; it should include the wall points (where the velocity is
    known exactly) so that reference points between the wall and the first node are interpolated,
    not extrapolated.
    """
    spline = CubicSpline(position, value)
    return float(np.max(np.abs(spline(ref_position) - ref_value)))


def poiseuille_bgk_bounce_back(
    y_lu: np.ndarray, height_lu: float, force_lu: float, nu_lu: float, magic_lambda: float
) -> np.ndarray:
    """Exact steady LBM solution of body-force driven Poiseuille flow with half-way bounce-back.

    The continuum profile is u(y) = F / (2 nu) * y (H - y) with the walls at y = 0 and y = H.
    For BGK/TRT with half-way bounce-back the discrete steady solution is this parabola shifted by
    the uniform slip 2 F (Lambda - 3/16) / (3 nu), Lambda = (tau+ - 1/2)(tau- - 1/2) (= (tau - 1/2)^2
    for BGK): the bulk scheme is exact for a parabola and the wall closure places the wall exactly
    half-way only at Lambda = 3/16 (He, Zou, Luo & Dembo, J. Stat. Phys. 87 (1997) 115, for BGK;
    Ginzburg, Verhaeghe & d'Humieres, Commun. Comput. Phys. 3 (2008) 427, for TRT).
    """
    parabola = force_lu / (2.0 * nu_lu) * y_lu * (height_lu - y_lu)
    slip = 2.0 * force_lu * (magic_lambda - 3.0 / 16.0) / (3.0 * nu_lu)
    return parabola + slip


def fit_exponential_rate(time: np.ndarray, signal: np.ndarray) -> float:
    """Rate ``k`` of ``signal = A exp(-k t)`` by a least-squares line through ``log(signal)``."""
    if np.any(signal <= 0.0):
        raise ValueError("signal must be positive to fit an exponential decay")
    slope, _ = np.polyfit(np.asarray(time, dtype=float), np.log(signal), 1)
    return float(-slope)


def dominant_frequency(signal: np.ndarray, dt: float) -> float | None:
    """Frequency (1/time) of the dominant oscillation of ``signal``, or None without one.

    Uses the mean period between upward zero crossings of the de-meaned signal, refined by
    linear interpolation of each crossing time. Returns None with fewer than three upward
    crossings (no periodic oscillation) or when the oscillation amplitude is below 1e-6 of the
    signal's scale (numerical noise, not shedding).
    """
    x = np.asarray(signal, dtype=float)
    x = x - x.mean()
    scale = max(float(np.max(np.abs(signal))), 1e-30)
    if float(np.max(np.abs(x))) < 1e-6 * scale:
        return None
    idx = np.nonzero((x[:-1] < 0.0) & (x[1:] >= 0.0))[0]
    if idx.size < 3:
        return None
    frac = -x[idx] / (x[idx + 1] - x[idx])
    crossings = (idx + frac) * dt
    return float(1.0 / np.mean(np.diff(crossings)))


# --- analytic flows ------------------------------------------------------------------------------


def taylor_green_2d(
    shape: tuple[int, int], u0_lu: float, nu_lu: float, t_lu: float, rho0_lu: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Decaying 2D Taylor-Green vortex on a periodic box of ``shape`` nodes (exact Navier-Stokes).

    ``u = -u0 cos(kx x) sin(ky y) e^{-nu (kx^2 + ky^2) t}``, ``v = u0 (kx/ky) sin(kx x) cos(ky y)
    e^{...}``, pressure ``p = -rho0 u0^2/4 (cos(2 kx x) + (kx/ky)^2 cos(2 ky y)) e^{-2 nu k^2 t}``
    (Taylor & Green, Proc. R. Soc. A 158 (1937) 499), kx = 2 pi/nx, ky = 2 pi/ny, nodes at integer
    positions. Returns ``(rho (nx, ny), u (2, nx, ny))`` with ``rho = rho0 + p / cs2``.
    """
    nx, ny = shape
    kx, ky = 2.0 * np.pi / nx, 2.0 * np.pi / ny
    x, y = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    decay = np.exp(-nu_lu * (kx * kx + ky * ky) * t_lu)
    u = np.stack(
        [
            -u0_lu * np.cos(kx * x) * np.sin(ky * y) * decay,
            u0_lu * (kx / ky) * np.sin(kx * x) * np.cos(ky * y) * decay,
        ]
    )
    p = -rho0_lu * u0_lu**2 / 4.0 * (np.cos(2 * kx * x) + (kx / ky) ** 2 * np.cos(2 * ky * y))
    rho = rho0_lu + 3.0 * p * decay**2
    return rho, u


def taylor_green_3d_initial(n: int, u0_lu: float, rho0_lu: float = 1.0):
    """Initial 3D Taylor-Green vortex on a periodic cube of ``n`` nodes a side.

    ``u = u0 sin(kx) cos(ky) cos(kz)``, ``v = -u0 cos(kx) sin(ky) cos(kz)``, ``w = 0`` with the
    pressure of the incompressible solution ``p = rho0 u0^2/16 (cos 2kx + cos 2ky)(cos 2kz + 2)``
    (Brachet et al., J. Fluid Mech. 130 (1983) 411), k = 2 pi / n. At low Reynolds number
    ``Re_k = u0 / (nu k)`` the velocity decays as ``exp(-3 nu k^2 t)``; the nonlinear transfer
    changes that rate only at order ``Re_k^2``. Returns ``(rho (n,n,n), u (3,n,n,n), mode)``,
    ``mode`` the unit-amplitude velocity pattern for :func:`mode_amplitude`.
    """
    k = 2.0 * np.pi / n
    x, y, z = np.meshgrid(np.arange(n), np.arange(n), np.arange(n), indexing="ij")
    mode = np.stack(
        [
            np.sin(k * x) * np.cos(k * y) * np.cos(k * z),
            -np.cos(k * x) * np.sin(k * y) * np.cos(k * z),
            np.zeros_like(x, dtype=float),
        ]
    )
    p = rho0_lu * u0_lu**2 / 16.0 * (np.cos(2 * k * x) + np.cos(2 * k * y)) * (np.cos(2 * k * z) + 2)
    return rho0_lu + 3.0 * p, u0_lu * mode, mode


def mode_amplitude(u: np.ndarray, mode: np.ndarray) -> float:
    """Least-squares amplitude ``a`` of ``u ~ a * mode`` (projection on one velocity pattern)."""
    return float(np.sum(u * mode) / np.sum(mode * mode))


def relative_l2_error(value: np.ndarray, reference: np.ndarray) -> float:
    """``||value - reference||_2 / ||reference||_2`` over all components and nodes."""
    return float(np.linalg.norm(value - reference) / np.linalg.norm(reference))


def couette_cylinder_torque(
    mu: float, omega: float, radius_inner: float, radius_outer: float
) -> float:
    """Torque per unit depth the fluid exerts on an inner cylinder rotating at ``omega`` inside a
    fixed concentric cylinder (steady circular Couette flow; e.g. Landau & Lifshitz, Fluid
    Mechanics, section 18): ``-4 pi mu omega R1^2 R2^2 / (R2^2 - R1^2)`` (opposes the rotation).
    """
    if not 0.0 < radius_inner < radius_outer:
        raise ValueError("radii must satisfy 0 < radius_inner < radius_outer")
    r1s, r2s = radius_inner**2, radius_outer**2
    return -4.0 * np.pi * mu * omega * r1s * r2s / (r2s - r1s)


def double_shear_layer(
    n: int, u0_lu: float, kappa: float = 80.0, delta: float = 0.05
) -> np.ndarray:
    """Doubly periodic thin shear layer of Minion & Brown (J. Comput. Phys. 138 (1997) 734).

    ``u = u0 tanh(kappa (y/L - 1/4))`` for ``y <= L/2``, ``u0 tanh(kappa (3/4 - y/L))`` above,
    ``v = delta u0 sin(2 pi (x/L + 1/4))`` on an ``n x n`` periodic grid (L = n). Returns
    ``u (2, n, n)``.
    """
    x, y = np.meshgrid(np.arange(n) + 0.5, np.arange(n) + 0.5, indexing="ij")
    yy = y / n
    u = np.where(yy <= 0.5, np.tanh(kappa * (yy - 0.25)), np.tanh(kappa * (0.75 - yy)))
    v = delta * np.sin(2.0 * np.pi * (x / n + 0.25))
    return u0_lu * np.stack([u, v])
