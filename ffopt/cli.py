"""The command line: a thin typer layer over config, simulation and store.

Exit statuses: 0 success; 2 bad input (config, options, refused overwrite); 1 a run that fails
(unstable loop, divergence).  Errors print one line per problem and no traceback.
"""

from __future__ import annotations

import functools
import json
import time
from datetime import datetime
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from ffopt import __version__
from ffopt.errors import FfoptError, RunFailure

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="ffopt: automatic feedforward tuning experiments (batch-to-batch and online LS).",
)
console = Console(highlight=False)

ConfigArg = Annotated[Path, typer.Argument(help="YAML config file", show_default=False)]
SetOpt = Annotated[
    list[str] | None,
    typer.Option("--set", help="override a config key: dotted.key=value (value is YAML)"),
]


def handles_errors(command):
    """Translate the domain exception into its exit status, message lines on stderr."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except FfoptError as exc:
            for line in exc.lines:
                typer.echo(f"error: {line}", err=True)
            raise typer.Exit(exc.exit_code) from None

    return wrapper


def default_output(name: str) -> Path:
    """``runs/<name>-<timestamp>.h5``: a new file each run, so nothing is overwritten."""
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    path = Path("runs") / f"{name}-{stamp}.h5"
    n = 1
    while path.exists():
        path = Path("runs") / f"{name}-{stamp}-{n}.h5"
        n += 1
    return path


def _fmt(values) -> str:
    return ", ".join(f"{v:.8g}" for v in np.atleast_1d(values))


def print_loop_summary(loop) -> None:
    exp = loop.experiment
    console.print(
        f"[bold]{exp.name}[/bold]: {exp.estimator.label}; {loop.reference.n_tasks} tasks, "
        f"{loop.n_samples} samples at Ts = {exp.sample_time:g} s; "
        f"noise variance {exp.noise_variance:g}"
    )
    if loop.margins is None:
        console.print("loop: open loop (no feedback), the feedforward alone drives the plant")
    else:
        m = loop.margins
        console.print(
            f"loop: crossover {m.crossover_hz:.3f} Hz, phase margin {m.phase_margin_deg:.1f} deg, "
            f"gain margin {m.gain_margin_db:.1f} dB, closed loop stable "
            f"(max |pole| {m.max_pole_magnitude:.6f})"
        )
    tt = loop.feedforward.theta_true
    if tt is None:
        console.print("theta0: undefined (the shaper is not a multiple of the plant numerator)")
    elif not tt.exact:
        console.print(
            f"theta0: the plant denominator is not in the span of the basis; least-squares "
            f"projection {_fmt(tt.theta)} (relative residual {tt.relative_residual:.2e})"
        )


def print_task_table(result) -> None:
    tt = result.loop.feedforward.theta_true
    table = Table(title="per task", title_justify="left")
    for col in ("task", "theta", "theta0", "relative bias", "RMS error [m]", "max error [m]"):
        table.add_column(col, justify="left" if col == "task" else "right")
    notes = []
    for j in range(result.tasks.theta.shape[0]):
        theta = result.tasks.theta[j]
        theta0 = _fmt(tt.theta) if tt is not None else "-"
        bias = _fmt((theta - tt.theta) / tt.theta) if tt is not None else "-"
        flags = result.tasks.flags[j]
        if flags & 1:
            notes.append(f"task {j + 1}: Phi'Phi singular (no excitation): previous estimate kept")
        if flags & 2:
            notes.append(f"task {j + 1}: the initial window is still open (no excitation yet)")
        table.add_row(
            str(j + 1),
            _fmt(theta),
            theta0,
            bias,
            f"{result.tasks.rms_error[j]:.3e}",
            f"{result.tasks.max_error[j]:.3e}",
        )
    console.print(table)
    for note in notes:
        console.print(f"[yellow]note[/yellow]: {note}")


@app.command()
@handles_errors
def run(
    config: ConfigArg,
    set_: SetOpt = None,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="output HDF5 (default runs/NAME-TIME.h5)")
    ] = None,
    force: Annotated[bool, typer.Option(help="overwrite an existing output")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no tables")] = False,
) -> None:
    """Simulate the closed loop of CONFIG and write every signal to HDF5."""
    from ffopt.config import build_experiment, dump_config, load_config
    from ffopt.simulation import prepare, simulate
    from ffopt.store import check_writable, write_run

    cfg = load_config(config, set_ or [])
    path = out if out is not None else default_output(cfg.name)
    check_writable(path, force)
    loop = prepare(build_experiment(cfg))
    if not quiet:
        print_loop_summary(loop)
    start = time.perf_counter()
    result = simulate(loop)
    elapsed = time.perf_counter() - start
    write_run(path, result, dump_config(cfg), force=force)
    if not quiet:
        print_task_table(result)
        console.print(f"simulated in {elapsed:.3f} s; wrote {path}")
    if result.failed_at is not None:
        k = result.failed_at
        raise RunFailure(
            f"the run diverged: non-finite u or y0 at sample {k} (t = "
            f"{k * cfg.sample_time:.6g} s, task {int(result.task[k]) + 1}); "
            f"signals up to there are in {path}"
        )


@app.command()
@handles_errors
def validate(config: ConfigArg, set_: SetOpt = None) -> None:
    """Check CONFIG (and its overrides) and print the resolved config."""
    from ffopt.config import build_experiment, dump_config, load_config
    from ffopt.simulation import prepare

    cfg = load_config(config, set_ or [])
    prepare(build_experiment(cfg))
    typer.echo(dump_config(cfg), nl=False)
    typer.echo(f"# {config}: valid", err=True)


@app.command()
def schema() -> None:
    """Print the JSON Schema of the config (for editors)."""
    from ffopt.config import json_schema

    typer.echo(json.dumps(json_schema(), indent=2))


@app.command()
def version() -> None:
    """Print the ffopt version."""
    typer.echo(__version__)


def main() -> None:
    app()
