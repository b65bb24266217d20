"""``mlprl bench lbm``: fused LBM kernels against NumPy, lbmpy at its best and a measured roofline.

Every case is D2Q9 or D3Q19, float32, BGK (SRT), fully periodic. A rate is the median of
``repeats`` samples, each at least ``min_sample_s`` long (several steps on the large grids), after
a warm-up step. Ratios matter more than absolute figures: all numbers of one run come from the
same machine at the same moment.

- ``mlups``: our fused kernel (:class:`mlprl.lbm.LBM`, the same kernel the environments run);
  with the peer, its samples alternate with those of the fastest lbmpy configuration (``ours,
  lbmpy``, then ``lbmpy, ours``, ...), so that a change of the host's speed during a case, which
  a shared VM shows, falls on both.
- ``lbmpy_mlups``: the fastest lbmpy configuration for the case (:mod:`mlprl.bench.lbmpy_peer`:
  default, host-vectorised, global CSE, split, fixed sizes; each compiled once, a short timing
  chooses, then the chosen one is timed like ours), named in ``lbmpy_config``; its periodic ghost
  fill is part of its step. ``lbmpy_default_mlups``: the default configuration, timed the same way.
- ``lbmpy_check``: after the timed steps the peer's density and momentum sums equal the initial
  ones, and a short run of the chosen configuration from a random state matches ours; a failure
  is reported (``passed: false``) and makes ``mlprl bench lbm`` exit 1.
- roofline (:mod:`mlprl.bench.roofline`): bandwidth sampled before the first case and after each
  (:class:`mlprl.bench.bandwidth.BandwidthProbe`), each case using the larger of its two
  neighbouring samples; 2*q*4 B per node update; no fraction for cache-resident grids, a fraction
  above 1.0 reported as invalid.
- ``numpy_mlups`` (256x512 only): a plain NumPy step, ``np.roll`` streaming + BGK.
"""

from __future__ import annotations

import functools

import numpy as np

from mlprl.bench.host import describe_host
from mlprl.bench.lbmpy_peer import time_steps
from mlprl.bench.roofline import BANDWIDTH_RULE, bytes_model, roofline_entry
from mlprl.lbm import LBM, get_lattice

CASES = {
    "d2q9_256x512": ("D2Q9", (256, 512)),
    "d2q9_4096x4096": ("D2Q9", (4096, 4096)),
    "d3q19_128x128x128": ("D3Q19", (128, 128, 128)),
    "d3q19_256x256x256": ("D3Q19", (256, 256, 256)),
}
QUICK_SHAPES = {
    "d2q9_256x512": (64, 128),
    "d2q9_4096x4096": (256, 256),
    "d3q19_128x128x128": (24, 24, 24),
    "d3q19_256x256x256": (32, 32, 32),
}
#: grids of the lbmpy-against-ours check (small, not multiples of the vector width)
CHECK_SHAPES = {"D2Q9": (20, 37), "D3Q19": (9, 11, 21)}
TAU = 0.6


def _ours_solver(lattice: str, shape, device: str, batch=None) -> LBM:
    return LBM(lattice, shape, tau=TAU, collision="bgk", dtype=np.float32, device=device,
               batch=batch, guard_every=0)


def _ours(lattice: str, shape, device: str, repeats: int, min_sample_s: float,
          batch=None) -> dict:
    sim = _ours_solver(lattice, shape, device, batch)
    cells = int(np.prod(shape)) * (batch or 1)
    rate = time_steps(lambda: sim.step(1), cells, repeats, min_sample_s)
    sim.check_divergence()
    return rate


def numpy_step_factory(shape):
    """A plain NumPy D2Q9 BGK step (``np.roll`` streaming), the speed reference."""
    lat = get_lattice("D2Q9")
    c = lat.c
    w = lat.w.astype(np.float32).reshape(-1, 1, 1)
    cx = c[:, 0].astype(np.float32).reshape(-1, 1, 1)
    cy = c[:, 1].astype(np.float32).reshape(-1, 1, 1)
    omega = np.float32(1.0 / TAU)
    f = np.broadcast_to(w, (9,) + tuple(shape)).astype(np.float32)
    state = {"f": f}

    def step():
        f = state["f"]
        for i in range(9):
            f[i] = np.roll(f[i], (int(c[i, 0]), int(c[i, 1])), axis=(0, 1))
        rho = f.sum(axis=0)
        ux = (f * cx).sum(axis=0) / rho
        uy = (f * cy).sum(axis=0) / rho
        cu = cx * ux + cy * uy
        feq = w * rho * (1 + 3 * cu + np.float32(4.5) * cu * cu - np.float32(1.5) * (ux * ux + uy * uy))
        f += omega * (feq - f)

    return step



def _peer_fields(lattice: str, shape, threads: int, repeats: int, min_sample_s: float,
                 select_sample_s: float, cache: dict, ours_step=None) -> dict:
    """The case's lbmpy fields, or a note (and a skipped check) where lbmpy is missing.

    With ``ours_step`` the full timings of lbmpy take their samples in turn with ours
    (``ours_timing`` in the fields)."""
    from mlprl.bench import lbmpy_peer

    try:
        lbmpy_peer.import_lbmpy()
    except RuntimeError as exc:
        return {"lbmpy_mlups": None, "lbmpy_note": str(exc),
                "lbmpy_check": {"passed": None, "note": str(exc)}}
    configs = lbmpy_peer.candidate_configs(threads)
    return lbmpy_peer.best_peer(lattice, shape, TAU, configs, repeats, min_sample_s,
                                select_sample_s, cache=cache, check_shape=CHECK_SHAPES[lattice],
                                ours_step=ours_step)


def failed_checks(result: dict) -> list[str]:
    """Cases whose lbmpy check failed (``passed`` is False; a skipped check is None)."""
    return [key for key, row in result.items()
            if isinstance(row, dict) and row.get("lbmpy_check", {}).get("passed") is False]


def run_lbm_bench(device: str = "cpu", repeats: int = 5, quick: bool = False,
                  min_sample_s: float | None = None, peer: bool = True) -> dict:
    """Run the benchmark; returns the JSON-ready dict described in the module docstring.

    ``min_sample_s``: shortest timed sample (default 0.5 s, 0.05 s with ``quick``); ``peer``:
    time lbmpy (CPU only).
    """
    import numba

    if device not in ("cpu", "cuda"):
        raise ValueError(f"device must be 'cpu' or 'cuda', got {device!r}")
    if int(repeats) != repeats or repeats < 1:
        raise ValueError(f"repeats must be an integer >= 1, got {repeats!r}")
    if min_sample_s is None:
        min_sample_s = 0.05 if quick else 0.5
    if not (0 < min_sample_s <= 60):
        raise ValueError(f"min_sample_s must be in (0, 60] seconds, got {min_sample_s!r}")
    select_sample_s = min_sample_s / 5
    threads = numba.get_num_threads()
    host = describe_host(threads)
    bw_bytes = (64 << 20) if quick else max(256 << 20, 32 * (host["llc_bytes"] or 0))
    if device == "cuda":
        from mlprl.lbm.kernels_cuda import measure_device_bandwidth_gbs
        from mlprl.lbm.solver import require_cuda

        require_cuda()

        samples = [{"label": "start", "best_gbs": measure_device_bandwidth_gbs(bw_bytes)}]
        probe = None
    else:
        from mlprl.bench.bandwidth import BandwidthProbe

        probe = BandwidthProbe(bw_bytes)
        samples = [probe.sample("before " + next(iter(CASES)))]
    result: dict = {}
    cache: dict = {}
    keys = list(CASES)
    for n, key in enumerate(keys):
        lattice, shape = CASES[key]
        shape = QUICK_SHAPES[key] if quick else shape
        q = get_lattice(lattice).q
        cells = int(np.prod(shape))
        row: dict = {"shape": "x".join(map(str, shape)), "lattice": lattice}
        if device == "cpu" and peer:
            # ours and the fastest lbmpy configuration take their samples in turn, so that a
            # change of the host's speed during the case falls on both
            sim = _ours_solver(lattice, shape, device)
            ours_step = functools.partial(sim.step, 1)
            row.update(_peer_fields(lattice, shape, threads, repeats, min_sample_s,
                                    select_sample_s, cache, ours_step=ours_step))
            timing = row.pop("ours_timing", None)
            if timing is None:  # lbmpy missing: ours alone
                timing = time_steps(ours_step, cells, repeats, min_sample_s)
            sim.check_divergence()
            del sim, ours_step
            row["mlups"] = timing["mlups"]
            row["timing"] = timing
            if row.get("lbmpy_mlups"):
                row["vs_lbmpy"] = row["mlups"] / row["lbmpy_mlups"]
                row["vs_lbmpy_default"] = row["mlups"] / row["lbmpy_default_mlups"]
        else:
            timing = _ours(lattice, shape, device, repeats, min_sample_s)
            row["mlups"] = timing["mlups"]
            row["timing"] = timing
            row["lbmpy_mlups"] = None
            row["lbmpy_note"] = ("lbmpy peer timed on the CPU only" if device != "cpu"
                                 else "lbmpy peer not requested")
        if key == "d2q9_256x512":
            row["numpy_mlups"] = time_steps(numpy_step_factory(shape), cells, repeats,
                                            min_sample_s)["mlups"]
            row["vs_numpy"] = row["mlups"] / row["numpy_mlups"]
        after_label = f"after {key}" + (f", before {keys[n + 1]}" if n + 1 < len(keys) else "")
        if probe is not None:
            samples.append(probe.sample(after_label))
        else:
            samples.append({"label": after_label, "best_gbs": measure_device_bandwidth_gbs(bw_bytes)})
        row.update(roofline_entry(row["mlups"], q, cells,
                                  [samples[-2]["best_gbs"], samples[-1]["best_gbs"]],
                                  host["llc_bytes"]))
        result[key] = row
    if device == "cuda":
        shape = (64, 128) if quick else (256, 512)
        batch = 4 if quick else 64
        row = {"shape": f"{batch}x" + "x".join(map(str, shape)),
               "mlups": _ours("D2Q9", shape, device, repeats, min_sample_s, batch=batch)["mlups"],
               "lbmpy_mlups": None}
        row.update(roofline_entry(row["mlups"], 9, batch * int(np.prod(shape)),
                                  [s["best_gbs"] for s in samples], host["llc_bytes"]))
        result["d2q9_batch64_256x512"] = row
    failed = failed_checks(result)
    checks = [row.get("lbmpy_check", {}).get("passed") for row in result.values()]
    result["lbmpy_check"] = {"passed": (False if failed else (True if checks and all(checks)
                                                              else None)),
                             "failed_cases": failed}
    result["lbmpy_threads"] = threads if (device == "cpu" and peer) else None
    result["machine"] = host
    result["bandwidth_samples"] = samples
    result["bandwidth_bytes"] = 2 * (probe.nbytes if probe is not None else bw_bytes)
    result["bandwidth_rule"] = BANDWIDTH_RULE
    result["bytes_model"] = {"D2Q9": bytes_model(9), "D3Q19": bytes_model(19)}
    result["min_sample_s"] = min_sample_s
    result["repeats"] = repeats
    result["quick"] = bool(quick)
    result["device"] = device
    result["load_average_end"] = describe_host(threads)["load_average"]
    return result
