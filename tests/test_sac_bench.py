"""Smoke test of the SAC update benchmark (no timing is asserted: speed is for the benchmark)."""

from __future__ import annotations

import pytest

pytest.importorskip("stable_baselines3")

from mlprl.bench.sac import run_sac_bench  # noqa: E402


@pytest.mark.timeout(120)
def test_bench_reports_both_implementations_and_restores_threads():
    """One short round: the documented keys are present and positive, the ratio is their
    quotient (to the rounding of the report), and torch's thread count is restored."""
    import torch

    threads = torch.get_num_threads()
    result = run_sac_bench(threads=1, seconds=0.3, rounds=1)
    assert torch.get_num_threads() == threads
    for key in ("mlprl_updates_per_s", "sb3_updates_per_s", "mlprl_updates_per_cpu_s"):
        assert result[key] > 0
    assert result["threads"] == 1
    assert result["ratio"] == pytest.approx(
        result["mlprl_updates_per_s"] / result["sb3_updates_per_s"], rel=0.02
    )


def test_bench_rejects_bad_arguments():
    """threads, seconds and rounds out of range raise ValueError naming them."""
    for kwargs, name in [({"threads": 0}, "threads"), ({"seconds": 0.0}, "seconds")]:
        with pytest.raises(ValueError, match=name):
            run_sac_bench(**kwargs)
    with pytest.raises(ValueError, match="rounds"):
        run_sac_bench(rounds=0)
