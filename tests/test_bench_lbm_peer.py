"""The lbmpy peer of ``mlprl bench lbm``: its check, its configuration search and the roofline rules.

The physics reference is our own solver: lbmpy's SRT (BGK) with the same lattice, relaxation time
and periodic domain must give the same populations to float32 rounding (Krueger et al., *The
Lattice Boltzmann Method*, 2017, sec. 3.3: the BGK step conserves mass and momentum exactly, so
both sums are also checked on the peer alone).
"""

from __future__ import annotations

import builtins

import numpy as np
import pytest

from mlprl.bench import lbmpy_peer
from mlprl.bench.roofline import bytes_per_update, roofline_entry

pytest.importorskip("lbmpy")

TAU = 0.6
SHAPE = (12, 21)  # not a multiple of the vector width: remainder loops are exercised


@pytest.fixture(scope="module")
def vec_config():
    target = lbmpy_peer.host_vector_target()
    return lbmpy_peer.PeerConfig(vector=target, threads=1)


def test_peer_matches_ours_and_conserves(vec_config):
    result = lbmpy_peer.check_peer("D2Q9", SHAPE, TAU, vec_config, steps=3)
    assert result["passed"], result
    assert result["max_abs_diff_vs_ours"] <= lbmpy_peer.MATCH_TOL
    assert result["conservation"]["density_change"] <= result["conservation"]["tolerance"]


def test_check_catches_wrong_relaxation(vec_config):
    # omega 3 % off: still conserves mass and momentum, but no longer matches our BGK
    result = lbmpy_peer.check_peer("D2Q9", SHAPE, TAU, vec_config, steps=3,
                                   relaxation_rate=1.03 / TAU)
    assert not result["passed"]
    assert not result["match_passed"]
    assert result["max_abs_diff_vs_ours"] > 10 * lbmpy_peer.MATCH_TOL
    assert result["conservation"]["passed"]


def test_check_catches_broken_periodic_fill(vec_config):
    kernel = lbmpy_peer.build_kernel("D2Q9", SHAPE, TAU, vec_config)
    peer = lbmpy_peer.LbmpyPeer("D2Q9", SHAPE, TAU, vec_config, kernel=kernel)
    peer._fill = []  # ghost layers never refreshed: the domain is no longer periodic
    peer.set_state(lbmpy_peer.perturbed_state("D2Q9", SHAPE, TAU))
    before = peer.moments()
    for _ in range(3):
        peer.step()
    assert not lbmpy_peer.check_conservation(before, peer.moments(), peer.cells)["passed"]


def test_search_records_the_chosen_configuration():
    configs = [lbmpy_peer.PeerConfig(threads=1),
               lbmpy_peer.PeerConfig(vector=lbmpy_peer.host_vector_target(), threads=1),
               lbmpy_peer.PeerConfig(vector=lbmpy_peer.host_vector_target(), split=True,
                                     threads=1)]
    out = lbmpy_peer.best_peer("D2Q9", (16, 32), TAU, configs, repeats=1, min_sample_s=0.002,
                               select_sample_s=0.001, check_shape=SHAPE, check_steps=2)
    tried = out["lbmpy_candidates"]
    assert set(tried) == {c.name for c in configs}
    chosen = out["lbmpy_config"]["name"]
    fastest = max((name for name in tried if tried[name]["built"]),
                  key=lambda name: tried[name]["select_mlups"])
    assert chosen == fastest
    assert out["lbmpy_config"]["openmp_threads"] == 1
    assert out["lbmpy_config"]["stores"] in ("plain", "nontemporal")
    assert out["lbmpy_default_config"]["name"] == "default" or chosen == "default"
    assert out["lbmpy_check"]["passed"] is True
    # pystencils 2.0 rejects lbmpy's split; the search records it instead of failing
    if not tried["vec+split"]["built"]:
        assert "split" in tried["vec+split"]["error"].lower()


def test_missing_lbmpy_gives_a_clear_message(monkeypatch):
    real_import = builtins.__import__

    def no_lbmpy(name, *args, **kwargs):
        if name.split(".")[0] in ("lbmpy", "pystencils"):
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_lbmpy)
    with pytest.raises(RuntimeError, match=r"lbmpy is not importable.*'bench' extra"):
        lbmpy_peer.import_lbmpy()
    from mlprl.bench.lbm import _peer_fields

    fields = _peer_fields("D2Q9", (8, 8), 1, 1, 0.01, 0.01, {})
    assert fields["lbmpy_mlups"] is None
    assert "bench" in fields["lbmpy_note"]
    assert fields["lbmpy_check"]["passed"] is None


def test_roofline_marks_fraction_above_one_invalid():
    q, cells = 19, 256 ** 3
    bw = 10.0  # GB/s -> 10e9 / 152 B = 65.8 MLUPS
    roof = bw * 1e9 / bytes_per_update(q) / 1e6
    entry = roofline_entry(1.2 * roof, q, cells, [bw, 0.8 * bw], llc_bytes=8 << 20)
    assert entry["fraction_of_roofline"] is None
    assert entry["roofline_valid"] is False
    assert entry["roofline_invalid_fraction"] == pytest.approx(1.2)
    assert "invalid" in entry["roofline_note"] and "> 1.0" in entry["roofline_note"]
    ok = roofline_entry(0.7 * roof, q, cells, [bw, 0.8 * bw], llc_bytes=8 << 20)
    assert ok["roofline_valid"] and ok["fraction_of_roofline"] == pytest.approx(0.7)
    assert ok["bandwidth_gbs"] == bw  # the larger of the two neighbouring samples


def test_roofline_gives_cache_resident_grid_no_fraction():
    entry = roofline_entry(500.0, 9, 256 * 512, [20.0, 21.0], llc_bytes=8 << 20)
    assert entry["fraction_of_roofline"] is None
    assert "cache-resident" in entry["roofline_note"]
    assert bytes_per_update(9) == 72 and bytes_per_update(19) == 152
    assert bytes_per_update(19, write_allocate=True) == 228


def test_wave_state_is_positive_and_not_uniform():
    pop = lbmpy_peer.wave_state("D3Q19", (4, 5, 6))
    values = np.stack([pop(i) for i in range(19)])
    assert values.min() > 0 and np.ptp(values[1]) > 0


def test_interleaved_timing_alternates_the_samples():
    """Samples of the two steps come in turn, ``a b`` then ``b a``: each sample's calls are one
    contiguous run of the same step, so the call log is fixed by the order rule alone."""
    log: list[str] = []
    steps = {"a": lambda: log.append("a"), "b": lambda: log.append("b")}
    out = lbmpy_peer.time_interleaved(steps, cells=10, repeats=4, min_sample_s=1e-9)
    assert log[:4] == ["a", "a", "b", "b"]  # warm-up and the probe call of each
    runs = [log[4]]
    for name in log[5:]:
        if name != runs[-1][-1]:
            runs.append(name)
        else:
            runs[-1] += name
    # rounds "a b", "b a", "a b", "b a": neighbouring samples of one step form one run
    na, nb = out["a"]["steps_per_sample"], out["b"]["steps_per_sample"]
    assert "".join(r[0] for r in runs) == "ababa"
    assert [len(r) for r in runs] == [na, 2 * nb, 2 * na, 2 * nb, na]
    for name in "ab":
        assert len(out[name]["samples_mlups"]) == 4
        assert out[name]["interleaved_with"] == ["b" if name == "a" else "a"]


def test_search_times_ours_in_turn_with_the_fastest():
    from mlprl.lbm import LBM

    sim = LBM("D2Q9", (16, 32), tau=TAU, collision="bgk", dtype=np.float32, guard_every=0)
    calls = []

    def ours():
        calls.append(1)
        sim.step(1)

    configs = [lbmpy_peer.PeerConfig(threads=1)]
    out = lbmpy_peer.best_peer("D2Q9", (16, 32), TAU, configs, repeats=3, min_sample_s=0.002,
                               select_sample_s=0.001, check_shape=SHAPE, check_steps=2,
                               ours_step=ours)
    assert len(out["ours_timing"]["samples_mlups"]) == 3
    assert len(out["lbmpy_timing"]["samples_mlups"]) == 3
    assert len(calls) == 2 + 3 * out["ours_timing"]["steps_per_sample"]
    assert out["lbmpy_check"]["passed"] is True


def test_bench_lbm_on_cuda_without_a_gpu_says_so_in_one_line():
    """``mlprl bench lbm --device cuda`` on a machine without a CUDA GPU: exit code 2 and the
    solver's one-line message, no traceback (it used to fail inside the bandwidth probe)."""
    import os

    from numba import cuda
    from typer.testing import CliRunner

    from mlprl.cli import app

    if os.environ.get("NUMBA_ENABLE_CUDASIM") == "1" or cuda.is_available():
        pytest.skip("a CUDA device (or the simulator) is visible")
    result = CliRunner().invoke(app, ["bench", "lbm", "--device", "cuda", "--quick"])
    assert result.exit_code == 2
    assert result.output.strip().splitlines() == [
        "error: device='cuda' needs a CUDA GPU visible to numba-cuda (or NUMBA_ENABLE_CUDASIM=1 "
        "for the simulator); use device='cpu'"
    ]
