"""Rollout backends with several environment copies (:mod:`mlprl.rl.rollout_pool`,
:mod:`mlprl.rl.rollout_ray`): serial, subprocess and Ray pools under Algorithm 1's stage logic,
the update-to-data ratio held with N copies, checkpoints, and worker faults."""

from __future__ import annotations

import dataclasses
import os
import signal

import pytest
import torch
from typer.testing import CliRunner

from mlprl.cli import app
from mlprl.envs.toy import make_toy_ladder
from mlprl.rl.api import MethodConfig, make_method
from mlprl.rl.config import SACConfig
from mlprl.rl.rollout import RolloutConfig
from mlprl.rl.rollout_pool import pool_placement

torch.set_num_threads(1)

LEVEL_STEPS, FILTER_STEPS = (41, 31), 23  # odd budgets: the last round of a stage is partial


def _config(rollout: RolloutConfig, **kw) -> MethodConfig:
    sac = SACConfig(batch_size=16, hidden_sizes=(16, 16), learning_starts=20, buffer_size=10_000,
                    seed=3)
    return MethodConfig(sac=sac, level_steps=LEVEL_STEPS, filter_steps=FILTER_STEPS, seed=5,
                        rollout=rollout, **kw)


def _snapshot(method) -> dict[str, torch.Tensor]:
    pol = getattr(method, "policy", None) or method.learner.actor  # sac: the learner's actor
    out = {f"policy.{k}": v.detach().clone() for k, v in pol.state_dict().items()}
    out.update({f"critic.{k}": v.detach().clone()
                for k, v in method.learner.critic.state_dict().items()})
    return out


def _record_run(method, on_step=None):
    """Train to the end, counting updates and snapshotting modules at stage starts and ends."""
    rec = {"updates": 0, "starts": {}, "ends": {}, "sizes": {}, "steps": []}
    update = method.learner.update

    def counted(*args, **kwargs):
        rec["updates"] += 1
        return update(*args, **kwargs)

    method.learner.update = counted

    def cb(ev):
        t = getattr(ev, "type", None)
        if t == "stage_start":
            rec["starts"][ev.stage] = _snapshot(method)
            rec["sizes"][ev.stage] = method.buffer.size
        elif t == "stage_end":
            rec["ends"][ev.stage] = _snapshot(method)
        elif t == "step":
            rec["steps"].append(ev.global_step)
            if on_step is not None:
                on_step(ev)
        return True

    try:
        method.train(cb)
    finally:
        method.close()
    return rec


@pytest.fixture(scope="module")
def reference():
    """The one-environment serial run of the progressive plan on the toy ladder."""
    method = make_method("progressive", make_toy_ladder((6, 10), max_episode_steps=25),
                         _config(RolloutConfig()))
    return method, _record_run(method)


def _check_stage_logic(method, rec, reference) -> None:
    ref, ref_rec = reference
    total = LEVEL_STEPS[0] + FILTER_STEPS + LEVEL_STEPS[1]
    assert method.global_step == ref.global_step == total
    assert [t["end_step"] - t["start_step"] for t in method.stage_timeline] == [41, 23, 31]
    # N env steps per round -> N x UTD updates: exactly the one-environment run's count
    assert rec["updates"] == ref_rec["updates"] > 0 and method._updates_owed == 0
    assert rec["steps"] == list(range(1, total + 1))  # every transition logged once, in order
    # level switch: buffer cleared; filter -> residual at one level: kept
    assert rec["sizes"] == {0: 0, 1: 0, 2: FILTER_STEPS}

    def changed(a, b):
        return {k for k in a if not torch.equal(a[k], b[k])}

    filt = changed(rec["starts"][1], rec["ends"][1])
    assert filt and all(k.startswith("policy.filters.") for k in filt)
    resid = changed(rec["starts"][2], rec["ends"][2])
    assert not any(k.startswith(("policy.filters.", "policy.base.")) for k in resid)
    assert any(k.startswith("critic.") for k in resid)


@pytest.mark.parametrize("mode,workers", [("serial", 3), ("subprocess", 2)])
def test_pool_runs_algorithm_1_with_the_one_env_update_count(reference, mode, workers) -> None:
    """N copies (in-process, or one worker process each): the plan's stage budgets are met
    exactly, the update count equals the one-environment run's (UTD held), the buffer is cleared
    at the level switch only, and frozen modules stay bit-for-bit unchanged."""
    rc = RolloutConfig(mode=mode, workers=workers, pin_threads=False)
    method = make_method("progressive", make_toy_ladder((6, 10), max_episode_steps=25),
                         _config(rc))
    rec = _record_run(method)
    _check_stage_logic(method, rec, reference)
    assert method.dropped_episodes == 0 and method._pool.restarts == 0


def test_each_copy_resets_with_its_own_seed() -> None:
    """Every copy's episodes start from reset seeds drawn from the run's generator: no two
    resets share a seed, and the same run seed gives the same seeds again."""

    def run():
        seen: list[int] = []
        ladder = make_toy_ladder((6,), max_episode_steps=10)

        def factory():
            env = ladder[0]()
            reset = env.reset

            def recording_reset(*, seed=None, options=None):
                seen.append(seed)
                return reset(seed=seed, options=options)

            env.reset = recording_reset
            return env

        sac = SACConfig(batch_size=8, hidden_sizes=(8, 8), learning_starts=10, seed=1)
        m = make_method("sac", [factory], MethodConfig(
            sac=sac, level_steps=(60,), seed=9, rollout=RolloutConfig(workers=3)))
        m.train()
        m.close()
        return seen

    a, b = run(), run()
    assert len(a) >= 6 and len(set(a)) == len(a) and a == b


def test_pool_checkpoint_resume_matches_the_uninterrupted_run(tmp_path) -> None:
    """A two-copy run stopped mid-stage, saved and loaded (owed updates included) finishes
    with the uninterrupted run's step and update counts."""
    rc = RolloutConfig(workers=2)
    ladder = make_toy_ladder((6, 10), max_episode_steps=25)
    full = make_method("progressive", ladder, _config(rc))
    full_rec = _record_run(full)
    part = make_method("progressive", ladder, _config(rc))
    n = {"u": 0}
    upd = part.learner.update

    def counted(*a, **k):
        n["u"] += 1
        return upd(*a, **k)

    part.learner.update = counted
    part.train(lambda ev: not (ev.type == "step" and ev.global_step >= 30))
    assert part.global_step == 30 and part._updates_owed > 0
    part.save(tmp_path / "ckpt")
    part.close()
    resumed = type(part).load(tmp_path / "ckpt", ladder)
    assert resumed._updates_owed == part._updates_owed
    rec = _record_run(resumed)
    assert resumed.global_step == full.global_step
    assert n["u"] + rec["updates"] == full_rec["updates"]


def _kill_one_worker_mid_run(mode: str, pid_of) -> None:
    rc = RolloutConfig(mode=mode, workers=2, pin_threads=False)
    cfg = dataclasses.replace(_config(rc), sac_steps=90)
    ladder = make_toy_ladder((6, 10), max_episode_steps=25)
    ref = make_method("sac", ladder, dataclasses.replace(cfg, rollout=RolloutConfig()))
    ref_rec = _record_run(ref)
    method = make_method("sac", ladder, cfg)
    killed = {}

    def on_step(ev):
        if ev.global_step >= 40 and not killed:
            killed["pid"] = pid_of(method)
            os.kill(killed["pid"], signal.SIGKILL)

    with pytest.warns(RuntimeWarning, match="environment worker lost"):
        rec = _record_run(method, on_step)
    assert killed and method._pool.restarts == 1 and method.dropped_episodes == 1
    assert method.global_step == 90 and rec["steps"] == list(range(1, 91))
    # update count = UTD x stored transitions past the warm-up: as in the run without a fault
    assert rec["updates"] == ref_rec["updates"] and method._updates_owed == 0


def test_a_killed_subprocess_worker_is_restarted_and_only_its_episode_dropped() -> None:
    """SIGKILL one of two worker processes mid-run: a warning, a new worker, one dropped
    episode, and the run finishes its budget with consistent counters."""
    _kill_one_worker_mid_run("subprocess", lambda m: m._pool.worker_pid(1))


def test_jet_tiny_ladder_with_two_subprocess_workers() -> None:
    """The jet task's tiny ladder (32x64 -> 64x128) with two worker processes: the progressive
    plan finishes, lattice updates are counted at both levels by the run's cost meter, and the
    level switch clears the buffer."""
    from mlprl.experiments.config import build_config
    from mlprl.experiments.costs import CostMeter
    from mlprl.experiments.envs import plan_ladder
    from mlprl.experiments.methodcfg import method_config
    from mlprl.experiments.runner import LevelEnvFactory

    cfg = build_config({
        "method": "progressive",
        "env": {"id": "mlprl/JetFlowControl-v0", "ladder": "tiny", "max_episode_steps": 10},
        "sac": {"batch_size": 16, "hidden_sizes": [16, 16], "learning_starts": 16},
        "schedule": {"level_steps": [24, 13], "filter_steps": 9},
        "devices": {"rollout": "subprocess", "workers": 2, "pin_threads": False},
        "progressive": {"residual_gate_episodes": 0},  # the plan's steps only, no gate
    })
    plan = plan_ladder(cfg.env)
    meter = CostMeter(2)
    factories = [LevelEnvFactory(plan, i, cfg.env, meter) for i in range(2)]
    method = make_method("progressive", factories, method_config(cfg, 2, lambda m: None))
    assert method.config.rollout.workers == 2
    rec = _record_run(method)
    assert method.global_step == 24 + 9 + 13 and method.dropped_episodes == 0
    assert rec["sizes"][1] == 0
    assert [c.steps for c in meter.levels] == [24, 22]
    assert all(c.lattice_updates > 0 for c in meter.levels)
    assert method.lattice_updates_total == meter.lattice_updates


def test_pool_placement_pins_workers_to_disjoint_cores() -> None:
    """N workers on N cores each get their own core (the learner unpinned); with a core to
    spare the learner gets it; more workers than cores share round-robin."""
    assert pool_placement(2, 1, 1, [0, 1]) == (None, [{0}, {1}])
    assert pool_placement(2, 1, 1, [0, 1, 2]) == ({0}, [{1}, {2}])
    assert pool_placement(1, 1, 1, [0, 1]) == ({0}, [{1}])
    assert pool_placement(3, 1, 1, [0, 1]) == (None, [{0}, {1}, {0}])
    assert pool_placement(2, 2, 1, [0, 1, 2, 3]) == (None, [{0, 1}, {2, 3}])


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs two cores")
def test_bench_rollout_keeps_the_two_workers_on_two_cores() -> None:
    """`mlprl bench rollout --workers 1,2`: the one-worker pool pins this process to its learner
    core once started; the two-worker pool's workers must still get a core each (placed after
    that, both were pinned to the learner's core and ran at half speed)."""
    from mlprl.bench.rollout import run_rollout_bench

    cpus = sorted(os.sched_getaffinity(0))
    out = run_rollout_bench(env="toy", backend="subprocess", workers=(1, 2), steps=1, rounds=1)
    two = out["worker_cpus"]["2"]
    assert len(two) == 2 and all(len(c) == 1 for c in two) and two[0] != two[1]
    assert sorted(os.sched_getaffinity(0)) == cpus  # closing the pools restores this process


def test_rollout_config_names_the_bad_field() -> None:
    """Bad rollout settings are refused with the field and its allowed range."""
    with pytest.raises(ValueError, match="RolloutConfig.workers"):
        RolloutConfig(workers=0)
    with pytest.raises(ValueError, match="RolloutConfig.mode"):
        RolloutConfig(mode="mpi")
    with pytest.raises(ValueError, match="RolloutConfig.ray_max_restarts"):
        RolloutConfig(mode="ray", ray_max_restarts=-2)


def test_ray_missing_is_a_clear_error(monkeypatch) -> None:
    """Without Ray installed, asking for the ray backend says how to install the extra."""
    import sys

    from mlprl.rl.rollout_ray import import_ray

    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(RuntimeError, match=r"mlprl\[ray\]"):
        import_ray()


def test_bench_rollout_cli_json_and_bad_arguments() -> None:
    """``mlprl bench rollout`` prints one JSON object keyed by worker count; bad arguments exit
    2 with one line naming the parameter."""
    import json

    runner = CliRunner()
    res = runner.invoke(app, ["bench", "rollout", "--env", "toy", "--level", "0", "--backend",
                              "serial", "--workers", "1,2", "--steps", "3", "--rounds", "2",
                              "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert set(out["env_steps_per_s"]) == {"1", "2"} and out["backend"] == "serial"
    assert all(v > 0 for v in out["env_steps_per_s"].values())
    assert {"cpu", "cores", "llc", "isa"} <= set(out["machine"])
    for args, name in ((["--workers", "0"], "--workers"), (["--backend", "mpi"], "--backend"),
                       (["--level", "9"], "--level"), (["--device", "tpu"], "--device"),
                       (["--env", "cartpole"], "--env")):
        res = runner.invoke(app, ["bench", "rollout", *args])
        assert res.exit_code == 2 and name in res.output
        assert len(res.output.strip().splitlines()) == 1


# ---------------------------------------------------------------------- Ray (local cluster)
@pytest.fixture(scope="module")
def ray_local():
    ray = pytest.importorskip("ray")
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
             configure_logging=False)
    yield ray
    ray.shutdown()


def test_ray_backend_runs_algorithm_1(ray_local, reference) -> None:
    """Two Ray actors on a local cluster: the same stage logic and update count as the
    one-environment run."""
    method = make_method("progressive", make_toy_ladder((6, 10), max_episode_steps=25),
                         _config(RolloutConfig(mode="ray", workers=2)))
    rec = _record_run(method)
    _check_stage_logic(method, rec, reference)
    assert method.dropped_episodes == 0 and method._pool.restarts == 0
    assert ray_local.is_initialized()  # the pool leaves a cluster it did not start running


def test_a_killed_ray_actor_is_restarted_by_ray(ray_local) -> None:
    """SIGKILL one actor's process: Ray restarts it (max_restarts), the learner drops that
    copy's episode, counts it, and the run finishes its budget with consistent counters."""
    _kill_one_worker_mid_run("ray", lambda m: m._pool.worker_pid(1))


def _hanging_ladder(marker):
    """Toy ladder whose first environment built in a worker hangs at its 8th step (a simulation stuck in a kernel call); every later one is healthy."""
    import time as _time

    base = make_toy_ladder((6,), max_episode_steps=25)[0]
    main_pid = os.getpid()

    def factory():
        env = base()
        if os.getpid() == main_pid or marker.exists():  # only a worker's env hangs
            return env
        marker.write_text("built")
        step, count = env.step, [0]

        def hanging_step(action):
            count[0] += 1
            if count[0] == 8:
                _time.sleep(120.0)
            return step(action)

        env.step = hanging_step
        return env

    return [factory]


@pytest.mark.parametrize("mode", ["subprocess", "ray"])
def test_a_hung_worker_is_timed_out_restarted_and_its_episode_dropped(mode, tmp_path,
                                                                      request) -> None:
    """A copy that stops answering is killed after ``worker_timeout_s`` and restarted (Ray:
    ``ray.kill`` lets Ray restart the actor); its episode is dropped and counted and the run
    finishes its budget."""
    if mode == "ray":
        request.getfixturevalue("ray_local")
    sac = SACConfig(batch_size=8, hidden_sizes=(8, 8), learning_starts=10, buffer_size=500,
                    seed=3)
    rc = RolloutConfig(mode=mode, workers=2, pin_threads=False, worker_timeout_s=3.0)
    method = make_method("sac", _hanging_ladder(tmp_path / "hung"),
                         MethodConfig(sac=sac, level_steps=(40,), seed=4, rollout=rc))
    with pytest.warns(RuntimeWarning, match="did not answer within 3 s"):
        rec = _record_run(method)
    assert method._pool.restarts == 1 and method.dropped_episodes == 1
    assert method.global_step == 40 and rec["steps"] == list(range(1, 41))


def test_bench_train_modes_hold_one_update_per_transition() -> None:
    """`mlprl bench train --modes serial,subprocess:2`: both modes time the same plan at UTD 1
    (updates per timed transition within one round's rounding of 1), and a bad mode is an
    error naming --modes."""
    from pathlib import Path

    from mlprl.bench.train import parse_mode, run_train_bench

    toy = Path(__file__).resolve().parents[1] / "configs" / "toy.yaml"
    out = run_train_bench(toy, level=0, steps=20, repeats=1, modes=["serial", "subprocess:2"])
    for mode in ("serial", "subprocess:2"):
        assert out[mode]["steps_per_s"] > 0
        assert abs(out[mode]["updates_per_step"] - 1.0) <= 2 / 20
    assert out["modes"]["subprocess:2"] == {"rollout": "subprocess", "workers": 2,
                                            "learner_threads": 1}
    assert parse_mode("async@2", 1)["learner_threads"] == 2
    for bad in ("ray", "async:2", "subprocess:0", "serial@x"):
        with pytest.raises(ValueError, match="--modes"):
            parse_mode(bad, 1)
