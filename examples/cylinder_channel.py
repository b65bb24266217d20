"""Schaefer-Turek 2D cylinder benchmark with mlprl.lbm (how a user scripts a flow).

Channel 2.2 m x 0.41 m, cylinder of diameter 0.1 m centred at (0.2, 0.2), parabolic inflow with
mean speed 2/3 of the peak, no-slip walls (half-way bounce-back), outlet at the reference
pressure; Re = U_mean D / nu with nu = 1e-3 m^2/s (Schaefer & Turek 1996: 2D-1 is steady at
Re 20, 2D-2 periodic at Re 100). The fluid starts at rest and the inflow ramps up (sin^2) over
the first 40 % of the run, which keeps the channel's acoustic modes weak.

    python examples/cylinder_channel.py --re 20 --time 16
    python examples/cylinder_channel.py --re 100 --time 16 --device cpu

Prints one JSON line: ``cd`` and ``cl`` are time-averages over the last quarter of the run (for
steady flow: the steady values), ``cd_max`` and ``cl_max`` the maxima over that window (the
quantities Schaefer & Turek tabulate for Re 100), ``strouhal`` = f D / U_mean from the lift
signal (null when the lift does not oscillate), ``mlups`` = million fluid-node updates per
second of the whole stepping loop (force sampling and compilation on first use included).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from mlprl.lbm import LBM, UnitConversion

DIAMETER_PU, NU_PU, RHO_PU = 0.1, 1e-3, 1.0
LENGTH_PU, HEIGHT_PU, CENTRE_PU = 2.2, 0.41, (0.2, 0.2)


def run(re=100.0, cells_per_diameter=20, time_pu=16.0, device="cpu", u_mean_lu=0.05,
        collision="trt", sample_every=5, ramp_fraction=0.4):
    """Simulate ``time_pu`` seconds; returns the dict that ``main`` prints."""
    u_mean_pu = re * NU_PU / DIAMETER_PU
    units = UnitConversion(dim=2, characteristic_length_pu=DIAMETER_PU,
                           characteristic_length_lu=cells_per_diameter,
                           characteristic_velocity_pu=u_mean_pu,
                           characteristic_velocity_lu=u_mean_lu, viscosity_pu=NU_PU,
                           density_pu=RHO_PU)
    nx, ny = round(units.length_to_lu(LENGTH_PU)), round(units.length_to_lu(HEIGHT_PU))
    # node i sits at x = (i + 1/2) dx: the walls are half-way bounce-back, half a cell outside
    x, y = np.meshgrid(np.arange(nx) + 0.5, np.arange(ny) + 0.5, indexing="ij")
    cx, cy = (units.length_to_lu(c) for c in CENTRE_PU)
    radius = units.length_to_lu(DIAMETER_PU / 2)
    cylinder = (x - cx) ** 2 + (y - cy) ** 2 < radius**2
    box = tuple(slice(int(c - radius) - 2, int(c + radius) + 3) for c in (cx, cy))
    u_in = 1.5 * u_mean_lu * 4.0 * y[0] * (ny - y[0]) / ny**2  # parabola, peak 1.5 U_mean

    sim = LBM(lattice="D2Q9", shape=(nx, ny), tau=units.tau, collision=collision, device=device)
    inflow = np.stack([u_in, np.zeros(ny)])
    sim.set_face("x0", "velocity", velocity=0.0 * inflow)
    sim.set_face("x1", "pressure")  # open outlet at the reference density
    sim.set_face("y0", "wall")
    sim.set_face("y1", "wall")
    sim.set_solid(cylinder)
    sim.initialize(rho=1.0)  # fluid at rest; the inflow ramps up smoothly (few sound waves)

    to_coefficient = 2.0 / (RHO_PU * u_mean_pu**2 * DIAMETER_PU)
    steps = int(round(units.time_to_lu(time_pu)))
    ramp_steps = ramp_fraction * steps
    history = []
    tic = time.perf_counter()
    for k in range(steps // sample_every):
        if k * sample_every <= ramp_steps:  # sin^2 ramp of the inflow over the first part
            sim.set_face("x0", "velocity",
                         velocity=np.sin(0.5 * np.pi * k * sample_every / ramp_steps) ** 2 * inflow)
        sim.step(sample_every)
        force_lu, _ = sim.momentum_exchange(cylinder, (cx - 0.5, cy - 0.5), region=box)
        history.append(to_coefficient * units.force_to_pu(np.asarray(force_lu)))
    seconds = time.perf_counter() - tic

    window = np.array(history[-max(len(history) // 4, 1):])
    cd, cl = window[:, 0], window[:, 1]
    return {"cd": float(cd.mean()), "cl": float(cl.mean()),
            "strouhal": strouhal(cl, units.time_to_pu(sample_every), DIAMETER_PU / u_mean_pu),
            "mlups": sim.node_updates / seconds / 1e6, "cd_max": float(cd.max()),
            "cl_max": float(cl.max()), "re": re, "cells_per_diameter": cells_per_diameter,
            "time_pu": time_pu, "steps": sim.time_step, "tau": units.tau}


def strouhal(lift, dt_pu, d_over_u):
    """f D / U from the mean period between upward zero crossings of the de-meaned lift signal;
    None when the lift does not oscillate (peak-to-peak below 0.01) or shows < 2 full periods."""
    signal = lift - lift.mean()
    if np.ptp(signal) < 0.01:
        return None
    up = np.nonzero((signal[:-1] < 0) & (signal[1:] >= 0))[0]
    if up.size < 3:
        return None
    crossings = up + signal[up] / (signal[up] - signal[up + 1])  # linear interpolation
    return float(d_over_u / (np.mean(np.diff(crossings)) * dt_pu))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--re", type=float, default=100.0, help="Reynolds number U_mean D / nu")
    parser.add_argument("--cells-per-diameter", type=int, default=20)
    parser.add_argument("--time", type=float, default=16.0, help="simulated physical seconds")
    parser.add_argument("--device", choices=["cpu", "cuda", "numpy"], default="cpu")
    parser.add_argument("--collision", choices=["bgk", "trt", "rbgk_smagorinsky"], default="trt")
    args = parser.parse_args()
    print(json.dumps(run(args.re, args.cells_per_diameter, args.time, args.device,
                         collision=args.collision)))


if __name__ == "__main__":
    main()
