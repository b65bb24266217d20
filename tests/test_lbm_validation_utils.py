"""Checks of the solver-independent helpers used by the validation tests (tests/validation_utils.py)
and of the reference tables in tests/data/ (exact equalities or analytic identities)."""

from __future__ import annotations

import numpy as np
import pytest

from validation_utils import (
    couette_cylinder_torque,
    dominant_frequency,
    fit_exponential_rate,
    load_ghia_table,
    max_profile_deviation,
    mode_amplitude,
    poiseuille_bgk_bounce_back,
    taylor_green_2d,
    taylor_green_3d_initial,
)


def test_ghia_tables_match_published_values():
    """Spot values of Ghia, Ghia & Shin (1982) Tables I and II, and the 17 points per column."""
    u, v = load_ghia_table("u"), load_ghia_table("v")
    assert all(len(col) == 17 for col in (*u.values(), *v.values()))
    centre_u = np.flatnonzero(u["y"] == 0.5)[0]
    assert (u["u_re100"][centre_u], u["u_re1000"][centre_u]) == (-0.20581, -0.0608)
    centre_v = np.flatnonzero(v["x"] == 0.5)[0]
    assert (v["v_re100"][centre_v], v["v_re1000"][centre_v]) == (0.05454, 0.02526)
    assert u["u_re1000"].min() == -0.38289 and v["v_re1000"].min() == -0.5155
    with pytest.raises(ValueError, match="component"):
        load_ghia_table("w")


def test_profile_deviation_is_zero_on_a_resolved_cubic():
    """A cubic profile is reproduced exactly by the spline: deviation 0 up to round-off."""
    y = np.linspace(0.0, 1.0, 40)
    ref_y = np.array([0.05, 0.33, 0.9])
    cubic = lambda s: s**3 - 0.5 * s  # noqa: E731
    assert max_profile_deviation(y, cubic(y), ref_y, cubic(ref_y)) < 1e-3
    assert max_profile_deviation(y, cubic(y), ref_y, cubic(ref_y) + 0.1) == pytest.approx(0.1, 1e-2)


def test_poiseuille_reference_is_parabola_at_magic_lambda():
    """At Lambda = 3/16 the discrete solution is the continuum parabola (zero slip)."""
    y = np.arange(10) + 0.5
    exact = poiseuille_bgk_bounce_back(y, 10.0, 1e-5, 0.1, 3.0 / 16.0)
    np.testing.assert_allclose(exact, 1e-5 / 0.2 * y * (10 - y), rtol=1e-14)


def test_signal_helpers():
    """Exponential rate and frequency recovered exactly from synthetic signals."""
    t = np.linspace(0.0, 10.0, 200)
    assert fit_exponential_rate(t, 3.0 * np.exp(-0.7 * t)) == pytest.approx(0.7, rel=1e-12)
    t = np.arange(4000) * 0.01
    assert dominant_frequency(0.3 + np.sin(2 * np.pi * 1.7 * t), 0.01) == pytest.approx(1.7, 1e-3)
    assert dominant_frequency(np.full(100, 2.0), 0.01) is None


def test_taylor_green_fields_are_divergence_free_and_exact_modes():
    """Spectral divergence of the analytic vortices vanishes; the 3D mode projection is exact."""
    n = 16
    _, u = taylor_green_2d((n, n), 0.01, 0.1, 5.0)
    k = np.fft.fftfreq(n) * 2 * np.pi
    div = 1j * k[:, None] * np.fft.fft2(u[0]) + 1j * k[None, :] * np.fft.fft2(u[1])
    assert np.max(np.abs(div)) < 1e-12
    _, u3, mode = taylor_green_3d_initial(n, 0.02)
    assert mode_amplitude(u3, mode) == pytest.approx(0.02, rel=1e-14)
    kk = np.meshgrid(k, k, k, indexing="ij")
    div3 = sum(1j * kk[a] * np.fft.fftn(u3[a]) for a in range(3))
    assert np.max(np.abs(div3)) < 1e-12


def test_couette_torque_limits():
    """Opposes the rotation; tends to the unbounded-fluid torque -4 pi mu omega R1^2."""
    assert couette_cylinder_torque(1.0, 2.0, 1.0, 2.0) == pytest.approx(-4 * np.pi * 2 * 4 / 3)
    assert couette_cylinder_torque(1.0, 1.0, 1.0, 1e4) == pytest.approx(-4 * np.pi, rel=1e-7)
    with pytest.raises(ValueError, match="radius"):
        couette_cylinder_torque(1.0, 1.0, 2.0, 1.0)
