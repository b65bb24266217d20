"""The ``mlprl`` command line: bench (and, as they land, train, eval, report, render, demo).

Every subcommand imports its heavy modules lazily so that ``mlprl --help`` stays fast.
User mistakes (bad option values) end with a one-line message and exit code 2, never a traceback.
"""

from __future__ import annotations

import json
from enum import Enum

import typer

app = typer.Typer(
    name="mlprl",
    help="Multi-level progressive reinforcement learning in physical simulations.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
bench_app = typer.Typer(help="Benchmarks: LBM kernels, SAC updates, environment step costs.")
app.add_typer(bench_app, name="bench")


class Device(str, Enum):
    cpu = "cpu"
    cuda = "cuda"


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


@bench_app.command("lbm")
def bench_lbm(
    device: Device = typer.Option(Device.cpu, help="Where the fused kernels run."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
    repeats: int = typer.Option(5, min=5, help="Timed repeats per case (median reported)."),
    quick: bool = typer.Option(False, help="Small sizes only (a smoke run, not a measurement)."),
) -> None:
    """Time the fused LBM stream-collide kernels against NumPy, lbmpy and the memory roofline."""
    from mlprl.bench.lbm import run_lbm_bench

    try:
        result = run_lbm_bench(device=device.value, repeats=repeats, quick=quick)
    except (ValueError, RuntimeError) as exc:
        fail(str(exc))
    emit(result, as_json, "LBM fused stream-collide (MLUPS)")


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
    device: Device = typer.Option(Device.cpu, help="Simulation device."),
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


if __name__ == "__main__":  # pragma: no cover
    app()
