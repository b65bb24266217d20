"""The ``mlprl`` command line: train, eval, report, render, demo and bench.

Every subcommand imports its heavy modules lazily so that ``mlprl --help`` stays fast.
User mistakes (bad config values, unknown run folders, environments not installed) end with a
one-line message and exit code 2, never a traceback. See docs/experiments.md.
"""

from __future__ import annotations

import json
from enum import StrEnum

import typer

app = typer.Typer(
    name="mlprl",
    help="Multi-level progressive reinforcement learning in physical simulations.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
bench_app = typer.Typer(
    help="Benchmarks: LBM kernels, SAC updates, environment step costs, the kill-and-resume soak."
)
app.add_typer(bench_app, name="bench")


class Device(StrEnum):
    cpu = "cpu"
    cuda = "cuda"


EXIT_USAGE = 2
"""Exit code of a user mistake (bad config, CLI argument or run folder): one line, no traceback."""
EXIT_WRITE_FAILED = 3
"""Exit code of a run stopped because its folder could not be written (disk full, read-only)."""


def one_line(exc: BaseException) -> str:
    """An exception's message on one line (YAML and pydantic messages span several)."""
    return " ".join(str(exc).split())


def fail(message: str, code: int = 2) -> None:
    """Print a user-facing error (no traceback) and exit with ``code``."""
    typer.secho(f"error: {message}", err=True, fg=typer.colors.RED)
    raise typer.Exit(code)


def emit(result: dict, as_json: bool, title: str) -> None:
    """Print a benchmark result as one JSON object, or as rich tables."""
    if as_json:
        typer.echo(json.dumps(result))
        return
    from rich.console import Console
    from rich.table import Table

    console = Console()
    scalars = {k: v for k, v in result.items() if not isinstance(v, dict)}
    nested = {k: v for k, v in result.items() if isinstance(v, dict)}
    if nested:
        columns: list[str] = []
        for row in nested.values():
            for key in row:
                if key not in columns and not isinstance(row[key], (dict, list)):
                    columns.append(key)
        table = Table(title=title)
        table.add_column("case")
        for col in columns:
            table.add_column(col, justify="right")
        for name, row in nested.items():
            cells = []
            for col in columns:
                value = row.get(col)
                cells.append(f"{value:.4g}" if isinstance(value, float) else str(value))
            table.add_row(name, *cells)
        console.print(table)
    for key, value in scalars.items():
        console.print(f"{key}: {value}")


def _user_errors():
    """Exception types that are user mistakes (message, exit code 2)."""
    from mlprl.experiments.config import ConfigError

    return (ConfigError, ValueError, FileNotFoundError)


@app.command("train")
def train(
    config: str | None = typer.Argument(None, help="YAML config file (see configs/)."),
    out: str = typer.Option("runs", "--out", help="Folder that receives the run folder."),
    overrides: list[str] = typer.Option(  # noqa: B008
        [], "--set", help="Override a config field: --set sac.batch_size=64 (value parsed as YAML)."
    ),
    resume: str | None = typer.Option(None, "--resume", help="Continue the run in this folder."),
    quiet: bool = typer.Option(False, "--quiet", help="Plain log lines instead of a progress bar."),
    no_final_eval: bool = typer.Option(
        False, "--no-final-eval", help="Skip the evaluation on the full task suite at the end."
    ),
) -> None:
    """Train one method on one environment ladder (or resume a run with --resume DIR)."""
    from mlprl.experiments.config import load_config
    from mlprl.experiments.runner import TrainingRun

    try:
        if resume is not None:
            if config is not None or overrides:
                fail("--resume takes the run folder's own config; drop CONFIG and --set")
            run = TrainingRun.resume(
                resume, quiet=quiet,
                warn=lambda line: typer.secho(f"warning: {line}", err=True, fg=typer.colors.YELLOW),
            )
        else:
            if config is None:
                fail("give a CONFIG file (e.g. configs/jfc-tiny.yaml) or --resume DIR")
            cfg = load_config(config, overrides)
            run = TrainingRun.create(cfg, out, quiet=quiet)
    except _user_errors() as exc:
        fail(one_line(exc))
    except OSError as exc:  # the output folder cannot be written (full, read-only)
        fail(f"cannot write {exc.filename or out}: {exc.strerror or exc}", EXIT_WRITE_FAILED)
    typer.echo(f"run folder: {run.run_dir}")
    info = run.run(final_eval=not no_final_eval)
    if info["status"] == "failed":
        fail(run.failure or "the run folder could not be written", EXIT_WRITE_FAILED)
    typer.echo(
        f"{info['status']}: {info['global_step']} steps, {info['train_wall_s']:.1f} s training, "
        f"{info['lattice_updates']:.3e} lattice updates -> {run.run_dir}"
    )
    if info["status"] == "interrupted":
        raise typer.Exit(130)


@app.command("eval")
def evaluate(
    run_dir: str = typer.Argument(..., help="A run folder."),  # noqa: B008
    tasks: str | None = typer.Option(None, "--tasks", help="Task suite (default: the config's, jfc21)."),
    level: str = typer.Option("finest", "--level", help="finest, coarsest or a level index."),
    checkpoint: str | None = typer.Option(
        None, "--checkpoint", help="Checkpoint folder name or step (default: the latest)."
    ),
    no_variants: bool = typer.Option(
        False, "--no-variants", help="Progressive runs: skip the Table III ablation steps."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the result as one JSON object."),
) -> None:
    """Evaluate a run's checkpoint on a task suite (deterministic policy, Table II metrics)."""
    from mlprl.experiments.runner import evaluate_run_dir

    try:
        result, path = evaluate_run_dir(run_dir, checkpoint, level, tasks, not no_variants)
    except _user_errors() as exc:
        fail(one_line(exc))
    if as_json:
        typer.echo(json.dumps(result))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{run_dir}: {result['suite']} at {result['level_label']}")
    for col in ("policy", "avg reward/step", "pre-exits", "stable duration", "success ratio"):
        table.add_column(col, justify="right")
    for name, res in result["policies"].items():
        s = res["summary"]
        stable = "-" if s["stable_duration"] is None else f"{s['stable_duration']:.1f}"
        table.add_row(
            name, f"{s['avg_reward_per_step']:.3f}", str(s["pre_exits"]), stable,
            f"{s['success_ratio']:.2f}",
        )
    Console().print(table)
    typer.echo(f"written: {path}")


@app.command("report")
def report(
    run_dirs: list[str] = typer.Argument(..., help="Run folders (several seeds per method are aggregated)."),  # noqa: B008
    out: str = typer.Option("reports/latest", "--out", help="Report folder to write."),
    snapshot_task: str = typer.Option(
        "25", "--snapshot-task", help="Task of the Fig. 1 snapshot (as in mlprl render --task)."
    ),
    no_snapshot: bool = typer.Option(False, "--no-snapshot", help="Skip the Fig. 1 snapshot."),
) -> None:
    """Write report.md (Tables II and III, cost split) and the PNG figures (Figs. 1, 3, 4)."""
    from mlprl.experiments.report import write_report

    try:
        path = write_report(run_dirs, out, snapshot_task=None if no_snapshot else snapshot_task)
    except _user_errors() as exc:
        fail(one_line(exc))
    typer.echo(f"written: {path}")


@app.command("render")
def render(
    run_dir: str = typer.Argument(..., help="A run folder."),  # noqa: B008
    task: str = typer.Option(
        "25", "--task", help="Goal angle in degrees (25, -10.5), #INDEX into the suite, or x,y (fish)."
    ),
    out: str = typer.Option("episode.gif", "--out", help="GIF (or PNG for the last frame) to write."),
    level: str = typer.Option("finest", "--level", help="finest, coarsest or a level index."),
    checkpoint: str | None = typer.Option(None, "--checkpoint", help="Checkpoint (default: latest)."),
    fps: float = typer.Option(20.0, "--fps", min=1.0, max=120.0, help="Frames per second of the GIF."),
    every: int = typer.Option(1, "--every", min=1, help="Keep every n-th control step as a frame."),
) -> None:
    """Run the trained policy for one task and write a GIF of the episode."""
    from mlprl.experiments.render import render_run

    try:
        path, summary = render_run(run_dir, task, out, level, checkpoint, fps, every)
    except _user_errors() as exc:
        fail(one_line(exc))
    typer.echo(f"written: {path} ({summary})")


@app.command("demo")
def demo(
    out: str = typer.Option("reports/demo", "--out", help="Report folder."),
    runs: str = typer.Option("runs/demo", "--runs", help="Folder of the demo's run folders."),
    minutes: float | None = typer.Option(
        None, "--minutes", min=0.5, max=24 * 60.0,
        help="Target total duration in minutes (default: the demo file's, 20).",
    ),
    config: str | None = typer.Option(
        None, "--config", help="Base config (default: configs/demo.yaml of this checkout)."
    ),
    overrides: list[str] = typer.Option([], "--set", help="Override a field of the base config."),  # noqa: B008
    quiet: bool = typer.Option(False, "--quiet", help="Plain log lines instead of progress bars."),
    dry_run: bool = typer.Option(
        False, "--dry-run", help="Measure the costs and write the plan only (no training)."
    ),
) -> None:
    """The main job: progressive SAC vs plain SAC (equal wall time) vs PID, evaluated and reported."""
    from mlprl.experiments.demo import run_demo

    try:
        path = run_demo(out, runs, minutes, config, overrides, quiet, dry_run)
    except _user_errors() as exc:
        fail(one_line(exc))
    typer.echo(f"written: {path}")


@bench_app.command("lbm")
def bench_lbm(
    device: Device = typer.Option(Device.cpu, help="Where the fused kernels run."),  # noqa: B008
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
    repeats: int = typer.Option(5, min=5, help="Timed repeats per case (median reported)."),
    quick: bool = typer.Option(False, help="Small sizes only (a smoke run, not a measurement)."),
) -> None:
    """Time the fused LBM stream-collide kernels against NumPy, lbmpy and the memory roofline."""
    from mlprl.bench.lbm import failed_checks, run_lbm_bench

    try:
        result = run_lbm_bench(device=device.value, repeats=repeats, quick=quick)
    except (ValueError, RuntimeError) as exc:
        fail(str(exc))
    emit(result, as_json, "LBM fused stream-collide (MLUPS)")
    if failed_checks(result):
        typer.echo(f"lbmpy check failed: {', '.join(failed_checks(result))}", err=True)
        raise typer.Exit(1)


@bench_app.command("sac")
def bench_sac(
    threads: int = typer.Option(1, min=1, max=256, help="torch threads."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
    seconds: float = typer.Option(5.0, min=0.5, help="Timed seconds per implementation."),
) -> None:
    """SAC gradient updates per second, ours against stable-baselines3, same sizes."""
    from mlprl.bench.sac import run_sac_bench

    try:
        result = run_sac_bench(threads=threads, seconds=seconds)
    except (ValueError, RuntimeError) as exc:
        fail(str(exc))
    emit(result, as_json, "SAC updates per second")


@bench_app.command("env")
def bench_env(
    env: str = typer.Option("jfc", help="Environment family: jfc or fish."),
    ladder: str = typer.Option("cpu", help="Ladder preset name."),
    device: Device = typer.Option(Device.cpu, help="Simulation device."),  # noqa: B008
    repeats: int = typer.Option(5, min=1, help="Timed control steps per level (median)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Wall seconds and lattice updates per control step at each level of a ladder."""
    import importlib

    families = {"jfc": "mlprl.bench.env_jfc", "fish": "mlprl.bench.env_fish"}
    if env not in families:
        fail(f"--env must be one of {sorted(families)}, got {env!r}")
    module = importlib.import_module(families[env])
    try:
        result = module.run_env_bench(ladder=ladder, device=device.value, repeats=repeats)
    except (ValueError, RuntimeError) as exc:
        fail(str(exc))
    emit(result, as_json, f"{env} ladder {ladder!r}: cost per control step")


@bench_app.command("train")
def bench_train(
    config: str = typer.Option(None, "--config", help="Run config (default: configs/jfc-cpu.yaml)."),
    level: int = typer.Option(0, "--level", min=0, help="Ladder level of the config's ladder."),
    steps: int = typer.Option(300, "--steps", min=10, help="Timed control steps per sample."),
    repeats: int = typer.Option(3, "--repeats", min=1, help="Samples per mode (median)."),
    threads: int = typer.Option(1, "--threads", min=1, help="Threads of the simulation and of the learner, each."),
    modes: str = typer.Option("serial,async", "--modes", help="Comma-separated: serial, async, subprocess:N, each optionally @T learner threads."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Training control steps per second, serial against async rollout, UTD 1, same run."""
    from mlprl.bench.train import run_train_bench
    from mlprl.experiments.config import ConfigError

    try:
        result = run_train_bench(config, level=level, steps=steps, repeats=repeats, threads=threads,
                                 modes=[m for m in modes.split(",") if m.strip()])
    except (ValueError, RuntimeError, ConfigError) as exc:
        fail(str(exc))
    emit(result, as_json, "training control steps per second")


@bench_app.command("rollout")
def bench_rollout(
    env: str = typer.Option("jfc", "--env", help="Environment family: jfc or toy."),
    level: int = typer.Option(2, "--level", help="Ladder level."),
    backend: str = typer.Option("subprocess", "--backend", help="serial, subprocess or ray."),
    workers: str = typer.Option("1,2", "--workers", help="Worker counts, comma separated."),
    batch: int = typer.Option(None, "--batch", help="Copies per batched jet environment."),
    device: str = typer.Option("cpu", "--device", help="Simulation device: cpu or cuda."),
    ladder: str = typer.Option(None, "--ladder", help="Ladder (default: cpu for jfc, default for toy)."),
    steps: int = typer.Option(4, "--steps", help="Steps of every copy per sample (>= 1)."),
    rounds: int = typer.Option(5, "--rounds", help="Samples per worker count, interleaved (median)."),
    pin: bool = typer.Option(True, "--pin/--no-pin", help="subprocess: pin workers to cores."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Environment steps per second (every copy counted) per worker count, random actions."""
    from mlprl.bench.rollout import parse_workers, run_rollout_bench

    try:
        counts = parse_workers(workers)
        result = run_rollout_bench(env=env, level=level, backend=backend, workers=counts,
                                   batch=batch, device=device, ladder=ladder, steps=steps,
                                   rounds=rounds, pin_threads=pin)
    except (ValueError, RuntimeError) as exc:
        fail(one_line(exc))
    emit(result, as_json, f"{env} level {level}: environment steps per second ({backend})")


@bench_app.command("soak")
def bench_soak(
    config: str = typer.Argument(..., help="YAML config of the run to soak (e.g. configs/jfc-tiny.yaml)."),
    overrides: list[str] = typer.Option([], "--set", help="Override a config field (as in train)."),  # noqa: B008
    kills: int = typer.Option(20, "--kills", min=1, max=1000, help="SIGKILLs at random instants."),
    seed: int = typer.Option(0, "--seed", help="Seed of the kill instants."),
    delay: float = typer.Option(
        0.2, "--delay", min=0.0, max=10.0,
        help="Seconds slept before each checkpoint file is written (makes kills inside writes likely).",
    ),
    out: str = typer.Option("soak", "--out", help="Fresh folder for the runs and summary.json/.md."),
    timeout: float = typer.Option(1800.0, "--timeout", min=10.0, help="Seconds allowed per child process."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as one JSON object."),
) -> None:
    """Kill a real training run at random instants, resume it each time, check it (docs/reliability.md)."""
    from mlprl.bench.soak import run_soak

    try:
        summary = run_soak(config, overrides, kills, seed, out, delay, timeout, quiet=as_json)
    except _user_errors() as exc:
        fail(one_line(exc))
    except RuntimeError as exc:
        fail(one_line(exc), 1)
    if as_json:
        typer.echo(json.dumps(summary, default=str))
    else:
        from pathlib import Path

        typer.echo((Path(out) / "summary.md").read_text(), nl=False)
    if not summary["passed"]:
        raise typer.Exit(1)


if __name__ == "__main__":  # pragma: no cover
    app()
