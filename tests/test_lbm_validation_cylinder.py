"""The Schaefer-Turek cylinder example (examples/cylinder_channel.py) against the benchmark.

Reference: M. Schaefer & S. Turek, "Benchmark computations of laminar flow around a cylinder",
Notes Numer. Fluid Mech. 52 (1996) 547, case 2D-1 (Re 20, steady): cd in [5.57, 5.59],
cl in [0.0104, 0.0110].
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "cylinder_channel.py"


@pytest.fixture(scope="module")
def example():
    spec = importlib.util.spec_from_file_location("cylinder_channel", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_cylinder_re20_drag_on_coarse_grid(example):
    """2D-1 (Re 20) on a coarse grid: 10 cells per diameter (220 x 41 cells), TRT, 16 s
    simulated (inflow ramped over the first 6.4 s; cd, cl averaged over the last 4 s, longer
    than the 3.8 s period of the channel's slowest, weakly damped acoustic mode).

    Asserts cd within 5 % of the benchmark's 5.58, cl within [0, 0.03] (benchmark 0.0107; the
    lift is a small difference of large pressures, so only its sign and size are checked on
    this grid) and no Strouhal number (steady flow). The 5 % band covers the staircase
    bounce-back cylinder, whose effective diameter is uncertain by a fraction of a cell
    (measured: cd +3.9 % at 10 cells per diameter, +3.3 % at 20).
    """
    result = example.run(re=20.0, cells_per_diameter=10, time_pu=16.0, device="cpu")
    assert result["cd"] == pytest.approx(5.58, rel=0.05)
    assert 0.0 < result["cl"] < 0.03
    assert result["strouhal"] is None


def test_strouhal_helper_on_synthetic_lift(example):
    """A pure sine of frequency f gives St = f D / U exactly (interpolated zero crossings)."""
    dt, d_over_u = 1e-3, 0.1
    t = np.arange(5000) * dt
    lift = 0.02 + 0.8 * np.sin(2 * np.pi * 3.0 * t + 0.3)
    assert example.strouhal(lift, dt, d_over_u) == pytest.approx(0.3, rel=1e-4)
    assert example.strouhal(np.full(100, 0.01), dt, d_over_u) is None


def test_example_command_line_prints_one_json_line():
    """The script's CLI prints exactly one JSON line with the documented keys."""
    proc = subprocess.run(
        [sys.executable, str(EXAMPLE), "--re", "20", "--cells-per-diameter", "5", "--time", "0.2"],
        capture_output=True, text=True, timeout=120, check=True,
    )
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1
    result = json.loads(lines[0])
    assert {"cd", "cl", "strouhal", "mlups"} <= set(result)
    assert np.isfinite(result["cd"]) and result["mlups"] > 0
