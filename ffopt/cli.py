"""The command line: a thin typer layer over config, simulation and store.

Exit statuses: 0 success; 2 bad input (config, options, refused overwrite); 1 a run that fails
(unstable loop, divergence).  Errors print one line per problem and no traceback.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import json
import os
import signal
import sys
import threading
import time
from datetime import datetime
from pathlib import Path
from typing import Annotated, NoReturn

import typer

from ffopt._version import __version__
from ffopt.errors import FfoptError, InputError, OutputBusy, RunFailure

app = typer.Typer(
    rich_markup_mode="markdown",
    add_completion=True,
    no_args_is_help=True,
    help="ffopt: automatic feedforward tuning experiments (batch-to-batch and online, least "
    "squares and instrumental variables).  Start with a shipped example: `ffopt example` lists "
    "them, `ffopt example paper --out my.yaml && ffopt run my.yaml` runs the paper's case.",
)


class _Console:
    """rich's ``Console(highlight=False)``, made on first use, so that a command that prints
    nothing through it (``run -q``, ``sweep -q``) never imports rich's console (25-30 ms of
    start-up); a ``width`` set before then is the one it is made with."""

    def __init__(self) -> None:
        self.__dict__.update(real=None, width_asked=None)

    def made(self):
        if self.real is None:
            from rich.console import Console

            self.__dict__["real"] = Console(highlight=False, width=self.width_asked)
        return self.real

    def __getattr__(self, name: str):
        return getattr(self.made(), name)

    def __setattr__(self, name: str, value) -> None:
        if name == "width" and self.real is None:
            self.__dict__["width_asked"] = value
        else:
            setattr(self.made(), name, value)


console = _Console()


def output_width() -> int | None:
    """The tables' width, decided as each command starts: ``COLUMNS`` where it is set, the
    terminal's where there is one (None: rich asks it), else 120: tables are the product, so
    output that is piped or logged is not squeezed into 80 columns."""
    columns = os.environ.get("COLUMNS", "")
    if columns.isdigit() and int(columns) > 0:
        return int(columns)
    return None if sys.stdout.isatty() else 120


ConfigArg = Annotated[
    Path, typer.Argument(help="YAML config file", show_default=False, metavar="CONFIG")
]
SetOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--set", help="override a config key: dotted.key=value (value is YAML)", metavar="KEY=VALUE"
    ),
]
LabelOpt = Annotated[
    str | None,
    typer.Option(
        "--label", help="what reports call the result (default: the config's name)", metavar="TEXT"
    ),
]


#: Warnings meant for developers, not users: never printed as notes.
QUIET_WARNINGS = (ResourceWarning, DeprecationWarning, PendingDeprecationWarning, ImportWarning)


def _report_warnings(caught: list) -> None:
    """Warnings of the numerics (overflow in a marginal loop, log axes without positive data)
    become one-line notes on stderr, each once, instead of multi-line warnings."""
    seen = set()
    for w in caught:
        if issubclass(w.category, QUIET_WARNINGS):
            continue
        text = str(w.message).splitlines()[0] if str(w.message) else w.category.__name__
        if text not in seen:
            seen.add(text)
            typer.echo(f"note: {text}", err=True)


def debugging() -> bool:
    """``FFOPT_DEBUG`` asks for tracebacks only when it says so (``1``, ``true``, ``yes``):
    ``FFOPT_DEBUG=0`` or ``false`` keeps the one-line messages."""
    return os.environ.get("FFOPT_DEBUG", "").strip().lower() in {"1", "true", "yes"}


def handles_errors(command):
    """Translate the domain exception into its exit status, message lines on stderr; anything
    unexpected is one line and exit status 1, never a traceback (``FFOPT_DEBUG=1`` shows it)."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        import warnings

        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                return guarded(*args, **kwargs)
            finally:
                _report_warnings(caught)

    def guarded(*args, **kwargs):
        for stream in (sys.stdout, sys.stderr):  # file names that are not UTF-8 print as given
            with contextlib.suppress(AttributeError, ValueError):
                stream.reconfigure(errors="surrogateescape")
        console.width = output_width()
        try:
            return command(*args, **kwargs)
        except FfoptError as exc:
            for line in exc.lines:
                typer.echo(line, err=True)  # already "file:line: dotted.path: message"
            raise typer.Exit(exc.exit_code) from None
        except OSError as exc:  # unwritable output folder, full disk, ...
            where = f"{exc.filename}: " if exc.filename else ""
            typer.echo(f"{where}{exc.strerror or exc}", err=True)
            raise typer.Exit(2) from None
        except KeyboardInterrupt:
            typer.echo("interrupted (committed work is kept)", err=True)
            raise typer.Exit(130) from None
        except (typer.Exit, typer.Abort, SystemExit):
            raise
        except MemoryError:
            typer.echo("out of memory; lower FFOPT_MEMORY_LIMIT or the size of the run", err=True)
            raise typer.Exit(1) from None
        except Exception as exc:
            if debugging():
                raise
            message = str(exc).splitlines()[0] if str(exc) else ""
            hint = "the input may be numerically degenerate; FFOPT_DEBUG=1 shows the traceback"
            typer.echo(f"internal error: {exc.__class__.__name__}: {message} ({hint})", err=True)
            raise typer.Exit(1) from None

    return wrapper


def default_output(name: str, taken: frozenset = frozenset()) -> Path:
    """``runs/<name>-<timestamp>.h5``, or ``-1``, ``-2``, ... after it: a new file each run, so
    nothing is overwritten; a name another writer holds (or that is in ``taken``) is passed
    over."""
    from ffopt.store import unique_path

    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    names = (Path("runs") / (f"{name}-{stamp}.h5" if n == 0 else f"{name}-{stamp}-{n}.h5")
             for n in range(10_000))  # fmt: skip
    return unique_path(p for p in names if p not in taken)


def print_loop_summary(loop, noise: str | None = None) -> None:
    """The experiment and its loop in two lines; ``noise`` says what the noise is where it is
    not the config's variance (a noise sweep's levels)."""
    exp = loop.experiment
    n_tasks = loop.reference.n_tasks
    noise = noise or f"noise variance {exp.noise_variance:g}"
    console.print(
        f"[bold]{exp.name}[/bold]: {exp.estimator.label}; {n_tasks} "
        f"task{'s' if n_tasks != 1 else ''}, {loop.n_samples} samples at Ts = "
        f"{exp.sample_time:g} s; {noise}"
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
        if m.conditionally_stable:
            from ffopt.lti import conditional_stability_text

            console.print(f"  [yellow]note[/yellow]: the loop is "
                          f"{conditional_stability_text(m.lower_gain_margins)}")  # fmt: skip
        if len(m.crossovers_hz) > 1 or len(m.phase_crossovers_hz) > 1:  # the worst is above
            cross = ", ".join(
                f"{f:.1f} Hz ({pm:.1f} deg)"
                for f, pm in zip(m.crossovers_hz, m.phase_margins_deg, strict=True)
            )
            gains = ", ".join(
                f"{f:.1f} Hz ({g:.1f} dB)"
                for f, g in zip(m.phase_crossovers_hz, m.gain_margins_db, strict=True)
            )
            console.print(f"  every crossover: {cross}; every phase crossover: {gains}")
    for change, seg in zip(exp.plant_changes, loop.changes, strict=True):
        when = (f"from task {change.from_task}" if change.from_task is not None
                else f"at t = {change.at_time:g} s")  # fmt: skip
        m = seg.margins
        loop_text = ("open loop" if m is None else f"crossover {m.crossover_hz:.3f} Hz, phase "
                     f"margin {m.phase_margin_deg:.1f} deg, gain margin {m.gain_margin_db:.1f} "
                     f"dB, max |pole| {m.max_pole_magnitude:.6f}")  # fmt: skip
        truth = seg.theta_true
        theta_text = ("no theta0" if truth is None
                      else "theta0 " + ", ".join(f"{t:.6g}" for t in truth))  # fmt: skip
        console.print(f"plant change {when} (sample {seg.start}): {loop_text}; {theta_text}")
    ff = loop.feedforward
    if ff.theta_projection is None:
        console.print("theta0: undefined (the shaper is not a multiple of the plant numerator)")
    elif ff.theta_true is None:
        proj = ff.theta_projection
        console.print(
            "theta0: none, the basis does not span the plant denominator (relative residual "
            f"{proj.relative_residual:.2e}); biases are measured against the noise-free "
            "estimate of the same experiment"
        )


def print_table(data) -> None:
    """Render a :class:`ffopt.result_tables.TableData` with rich, then its notes."""
    from rich.markup import escape  # "[m]", "[kg]" are units, not rich's style tags
    from rich.table import Table

    table = Table(title=escape(data.title), title_justify="left")
    for i, col in enumerate(data.columns):
        justify = "left" if i == 0 or col == "parameter" else "right"
        table.add_column(escape(col), justify=justify, overflow="fold")  # never cut a number
    for row in data.rows:
        table.add_row(*(escape(cell) for cell in row))
    console.print(table)
    for note in data.notes:
        console.print(f"[yellow]note[/yellow]: {escape(note)}")


def print_task_table(run) -> None:
    """The per-task table of a :class:`ffopt.Run`."""
    from ffopt.result_tables import task_table

    t = run.tasks
    print_table(task_table(f"per task: {run.estimator}", t.theta, run.reference, t.rms_error,
                           t.max_error, t.flags, run.reference_column,
                           getattr(t, "condition", None), run.model.basis_names))  # fmt: skip


@app.command()
@handles_errors
def run(
    config: ConfigArg,
    set_: SetOpt = None,
    out: Annotated[
        str | None,
        typer.Option("--out", "-o", help="output HDF5 (default runs/NAME-TIME.h5)", metavar="PATH"),
    ] = None,
    force: Annotated[bool, typer.Option(help="overwrite an existing output")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no tables")] = False,
    label: LabelOpt = None,
) -> None:
    """Simulate the closed loop of CONFIG and write every signal to HDF5."""
    import ffopt

    cfg = ffopt.load_config(config, set_ or [])
    start = time.perf_counter()
    if out is not None:  # as given: "dir/" refused
        target = out
        result = ffopt.simulate(cfg, out=target, force=force, label=label)
    else:  # a default name another writer took in the same instant: the next one
        taken: set = set()
        while True:
            target = default_output(cfg.name, frozenset(taken))
            try:
                result = ffopt.simulate(cfg, out=target, force=False, label=label)
                break
            except OutputBusy:
                taken.add(target)
    path = Path(target)
    elapsed = time.perf_counter() - start
    if not quiet:
        print_loop_summary(result.loop)
        print_task_table(result)
        driver = result.loop.experiment.estimator.driver()
        compiled = driver.cache_counts[1]
        note = " (including compiling the kernel once; it is cached now)" if compiled else ""
        console.print(f"simulated in {elapsed:.3f} s{note}; wrote {path}")
    else:
        typer.echo(str(path))  # -q: only where the result went
    if result.failed_at is not None:
        k = result.failed_at
        raise RunFailure(
            f"the run diverged: non-finite u or y0 at sample {k} (t = "
            f"{k * cfg.sample_time:.6g} s, task {int(result.signals.task[k]) + 1}); "
            f"signals up to there are in {path}"
        )


@app.command()
@handles_errors
def validate(config: ConfigArg, set_: SetOpt = None) -> None:
    """Check CONFIG (and its overrides) and print the resolved config."""
    import ffopt
    from ffopt.config import build_experiment, dump_config
    from ffopt.lti import conditional_stability_text
    from ffopt.simulation import prepare

    cfg = ffopt.load_config(config, set_ or [])
    loop = prepare(build_experiment(cfg))  # what a run would refuse (an unstable loop)
    typer.echo(dump_config(cfg), nl=False)
    typer.echo(f"# {config}: valid", err=True)
    for margins in [loop.margins, *(c.margins for c in loop.changes)]:
        if margins is not None and margins.conditionally_stable:
            text = conditional_stability_text(margins.lower_gain_margins)
            typer.echo(f"# note: the loop is {text}", err=True)


sweep_app = typer.Typer(
    rich_markup_mode="markdown", no_args_is_help=True, help="Monte Carlo sweeps."
)
app.add_typer(sweep_app, name="sweep")


def point_label(sweep, i: int) -> str:
    """``noise variance 1e-13`` or ``estimator.forgetting = 0.99``: what point i of a sweep is."""
    if sweep.noise_sweep:
        return f"noise variance {sweep.noise_variance[i]:.3g}"
    value = sweep.values[i]
    text = f"{value:.6g}" if isinstance(value, float) else str(value)
    return f"{sweep.parameter} = {text}"


def print_sweep_tables(sweep) -> None:
    """Per point: MC mean +- half-width of its 99.7 % interval, theory, biases, RMS error."""
    from ffopt.result_tables import level_table

    if sweep.reference_name != "theta0":
        console.print("biases are against the noise-free estimate of each task (the basis "
                      "does not span the plant: no theta0)")  # fmt: skip
    for i in range(sweep.values.size):
        title = (f"{point_label(sweep, i)}: {int(sweep.count[i])} realizations, "
                 f"{sweep.estimator}")  # fmt: skip
        print_table(level_table(title, sweep.mean[i], sweep.mean_interval[i], sweep.theory[i],
                                sweep.reference[i], sweep.rms_error_mean[i],
                                list(sweep.basis_names), sweep.std[i],
                                sweep.theory_std[i]))  # fmt: skip


def print_sweep_summary(sweep) -> None:
    """One table, the report's: every point's estimate after the last task, against the
    theory and the bias reference."""
    import dataclasses

    from ffopt.result_tables import sweep_summary

    if sweep.reference_name != "theta0":
        console.print("biases are against the noise-free estimate of each task (the basis "
                      "does not span the plant: no theta0)")  # fmt: skip
    table = sweep_summary(sweep)
    print_table(dataclasses.replace(table, title=f"{table.title} ({sweep.realizations} "
                                    "realizations per point; --verbose: every task)"))  # fmt: skip


#: How often a sweep's progress bar is redrawn at most (rich's own default rate).
REDRAWS_PER_SECOND = 10


def _sweep_callbacks(path: Path, quiet: bool, noise: str | None = None):
    """The progress bar, the loop summary and the resume note of every sweep command (with
    ``quiet`` none: rich's progress and console are not even imported)."""
    if quiet:
        return contextlib.nullcontext(), {"on_loop": None, "on_start": None, "on_progress": None}
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    # redrawn when a shard is committed, not by a refresh thread: the sweep's process stays
    # single-threaded until its workers are forked (ffopt.kernel.ahead forks only then)
    progress = Progress(
        "[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
        TimeRemainingColumn(), console=console.made(), auto_refresh=False,
    )  # fmt: skip
    state = {}

    def on_loop(loop) -> None:
        print_loop_summary(loop, noise)

    def on_start(done: int, total: int) -> None:
        if done:
            console.print(f"resuming: {done} of {total} shards already computed in "
                          f"{path}.parts")  # fmt: skip
        state["task"] = progress.add_task("sweep", total=total, completed=done)
        progress.refresh()

    def on_progress(done: int) -> None:
        # at most REDRAWS_PER_SECOND redraws (each about 0.5 ms of the sweep's process, which
        # also commits every shard: a sweep of many small shards would redraw more than it
        # commits), and the last one always
        now = time.monotonic()
        last = done >= progress.tasks[0].total
        if last or now - state.get("drawn", -1.0) >= 1.0 / REDRAWS_PER_SECOND:
            state["drawn"] = now
            progress.update(state["task"], completed=done, refresh=True)
        else:
            progress.update(state["task"], completed=done)

    return progress, {"on_loop": on_loop, "on_start": on_start, "on_progress": on_progress}


def _sweep_with_progress(path: Path, quiet: bool, compute, verbose: bool = False,
                         noise: str | None = None) -> None:  # fmt: skip
    """Every sweep command: ``compute(**callbacks)`` (the API call) under the progress bar,
    then the summary (with ``verbose`` every point's per-task table) and the divergences."""
    progress, callbacks = _sweep_callbacks(path, quiet, noise)
    start = time.perf_counter()
    with progress:
        sweep = compute(**callbacks)
    elapsed = time.perf_counter() - start
    if not quiet:
        (print_sweep_tables if verbose else print_sweep_summary)(sweep)
        console.print(
            f"{sweep.values.size} points x {sweep.realizations} realizations x "
            f"{sweep.n_samples} samples in {elapsed:.2f} s; wrote {path}"
        )
    diverged = sweep.diverged
    if diverged:
        lines = [f"{len(diverged)} realization(s) diverged (excluded from the statistics):"]
        lines += [f"  {point_label(sweep, i)}, realization {r}, sample {k}"
                  for i, r, k in diverged]  # fmt: skip
        raise RunFailure(lines[0], lines=lines)


Realizations = Annotated[int, typer.Option(help="noise realizations per point (>= 2)", metavar="N")]
Jobs = Annotated[
    int | None,
    typer.Option(help="worker processes (default: every core this process may use)", metavar="N"),
]
Force = Annotated[bool, typer.Option(help="overwrite the output, discard old shards")]
Executor = Annotated[str, typer.Option(help="local or dask", metavar="local|dask")]
Scheduler = Annotated[
    str | None,
    typer.Option(help="dask scheduler address (with --executor dask)", metavar="ADDRESS"),
]
ShardSize = Annotated[
    int | None,
    typer.Option(help="realizations per committed shard (default: automatic)", metavar="N"),
]
Quiet = Annotated[bool, typer.Option("--quiet", "-q", help="no progress bar or tables")]
Verbose = Annotated[bool, typer.Option("--verbose", "-v", help="a per-task table per point")]


@sweep_app.command("noise")
@handles_errors
def sweep_noise(
    config: ConfigArg,
    levels: Annotated[
        str,
        typer.Option(
            help="noise variances: 1e-15,1e-14,1e-13 or start:stop:count (log-spaced)",
            metavar="LEVELS",
        ),
    ],
    realizations: Realizations,
    jobs: Jobs = None,
    set_: SetOpt = None,
    out: Annotated[
        str | None,
        typer.Option(
            "--out", "-o", help="output HDF5 (default runs/NAME-sweep.h5)", metavar="PATH"
        ),
    ] = None,
    force: Force = False,
    executor: Executor = "local",
    scheduler: Scheduler = None,
    shard_size: ShardSize = None,
    quiet: Quiet = False,
    verbose: Verbose = False,
    label: LabelOpt = None,
) -> None:
    """Monte Carlo bias sweep over noise levels, against the bias theory (docs/theory.md §3).

    Each realization is the full configured experiment with its own noise stream, keyed by
    (level, realization) from the config's seed.  Interrupted sweeps resume when the same
    command is run again.
    """
    import ffopt

    cfg = ffopt.load_config(config, set_ or [])
    target = out if out is not None else Path("runs") / f"{cfg.name}-sweep.h5"
    _sweep_with_progress(Path(target), quiet, verbose=verbose,
                         noise=f"swept noise variances {levels}",
                         compute=lambda **callbacks: ffopt.sweep_noise(
        cfg, levels, realizations, out=target, jobs=jobs, force=force, executor=executor,
        scheduler=scheduler, shard_size=shard_size, label=label, **callbacks))  # fmt: skip


@sweep_app.command("param")
@handles_errors
def sweep_param(
    key: Annotated[
        str,
        typer.Argument(
            help="config key, dotted as in --set (e.g. estimator.forgetting)",
            show_default=False,
            metavar="KEY",
        ),
    ],
    config: ConfigArg,
    values: Annotated[
        str,
        typer.Option(
            help="the values: a,b,c (YAML scalars), a YAML flow sequence '[{a: 1}, {a: "
            "2}]', or lo:hi:n (with --log log-spaced)",
            metavar="VALUES",
        ),
    ],
    realizations: Realizations,
    log: Annotated[bool, typer.Option("--log", help="lo:hi:n log-spaced")] = False,
    jobs: Jobs = None,
    set_: SetOpt = None,
    out: Annotated[
        str | None,
        typer.Option(
            "--out", "-o", help="output HDF5 (default runs/NAME-sweep-KEY.h5)", metavar="PATH"
        ),
    ] = None,
    force: Force = False,
    executor: Executor = "local",
    scheduler: Scheduler = None,
    shard_size: ShardSize = None,
    quiet: Quiet = False,
    verbose: Verbose = False,
    label: LabelOpt = None,
) -> None:
    """Monte Carlo sweep over the values of any config KEY, at the config's noise variance.

    Realization r sees the same noise stream at every value (common random numbers, keyed by
    the noise variance and r as in ``sweep noise``), so differences between values are not
    noise; the entry of a value equals ``sweep noise`` at that variance bit for bit.
    Interrupted sweeps resume when the same command is run again.
    """
    import ffopt

    if not Path(config).exists() and Path(key).exists():  # written CONFIG KEY: take it so
        key, config = str(config), Path(key)
    base = ffopt.load_config(config, set_ or [])
    safe_key = "".join(ch if ch.isalnum() or ch in "._-" else "_" for ch in key.strip())
    target = out if out is not None else Path("runs") / f"{base.name}-sweep-{safe_key}.h5"
    _sweep_with_progress(Path(target), quiet, verbose=verbose,
                         compute=lambda **callbacks: ffopt.sweep_param(
        config, key, values, realizations, set_ or [], log=log, out=target, jobs=jobs,
        force=force, executor=executor, scheduler=scheduler, shard_size=shard_size,
        label=label, **callbacks))  # fmt: skip


@app.command()
@handles_errors
def report(
    files: Annotated[
        list[Path],
        typer.Argument(help="run or sweep HDF5 files", show_default=False, metavar="FILES"),
    ],
    out: Annotated[
        Path | None,
        typer.Option(
            "--out", "-o", help="output folder (default runs/report-TIME)", metavar="FOLDER"
        ),
    ] = None,
    fmt: Annotated[
        str, typer.Option("--format", help="figure format: png, svg or pdf", metavar="png|svg|pdf")
    ] = "png",
    force: Annotated[bool, typer.Option(help="overwrite an existing report.html")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="only the page's path")] = False,
    label: Annotated[
        list[str] | None,
        typer.Option(
            "--label", help="what to call each file, in order (repeat the option)", metavar="TEXT"
        ),
    ] = None,
) -> None:
    """Draw the figures of runs and sweeps and write report.html, opening with the findings."""
    import ffopt

    folder = out if out is not None else Path("runs") / (
        "report-" + datetime.now().strftime("%Y%m%d-%H%M%S")
    )  # fmt: skip
    result = ffopt.report(files, folder, fmt=fmt, force=force, labels=label or None)
    if quiet:
        typer.echo(str(result.html))
        return
    from rich.markup import escape

    if result.headline:  # what the page opens with
        console.print(f"[bold]{escape(result.headline)}[/bold]")
    for finding in result.findings:
        console.print(f"[bold]{escape(finding.subject)}[/bold] ({finding.kind})")
        for sentence in finding.sentences:
            console.print(f"  {escape(sentence)}")
    for data in result.tables:
        print_table(data)
    console.print(f"wrote {len(result.files) - 1} figures and {result.html}")


@app.command()
@handles_errors
def example(
    name: Annotated[
        str | None,
        typer.Argument(
            help="an example's name (none: list them)", show_default=False, metavar="NAME"
        ),
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", help="write it to this file (else print it)", metavar="PATH"),
    ] = None,
    force: Annotated[bool, typer.Option(help="overwrite an existing --out")] = False,
) -> None:
    """List the shipped example configs, print one, or write it to a file to edit and run:
    ``ffopt example paper --out my.yaml && ffopt run my.yaml``."""
    import ffopt
    from ffopt.store import atomic_write_bytes, check_writable

    if name is None:
        if out is not None:
            raise InputError("--out: give the NAME of the example to write")
        known = ffopt.examples()
        width = max(len(n) for n in known)
        for key, line in known.items():
            typer.echo(f"{key:<{width}}  {line}")
        return
    text = ffopt.example_text(name)
    if out is None:
        typer.echo(text, nl=False)
        return
    check_writable(out, force)
    atomic_write_bytes(out, lambda fh: fh.write(text.encode()), force=force)
    typer.echo(f"wrote {out}; run it with: ffopt run {out}", err=True)


@app.command()
@handles_errors
def schema() -> None:
    """Print the JSON Schema of the config (for editors)."""
    from ffopt.config import json_schema

    typer.echo(json.dumps(json_schema(), indent=2))


@app.command()
@handles_errors
def version() -> None:
    """Print the ffopt version."""
    typer.echo(__version__)


def _interrupt_once(signum, frame):
    """SIGINT in the ``ffopt`` process: the first raises KeyboardInterrupt (exit 130 once the
    command's clean-up has run), later ones are ignored: a second Ctrl-C (an impatient user, a
    terminal that sends two) must not interrupt that clean-up or the exit, where it printed a
    traceback from the final flush."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    raise KeyboardInterrupt


def _exit_status(code) -> int:
    """The process's exit status for ``SystemExit(code)``, as the interpreter would give it."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code & 0xFF
    print(code, file=sys.stderr)
    return 1


def _end_process(status: int) -> NoReturn:
    """End the process at once with ``status``, once the ``atexit`` handlers have run and the
    standard streams are flushed.

    What this skips is the interpreter's own teardown (every module and object freed one by
    one, the compiler's and its JIT's included): 0.2-0.3 s of every command here, after its
    results were written (they are, atomically, before the command returns).  After Ctrl-C
    (exit 130) that teardown would also join the worker pool's threads, where a second Ctrl-C
    printed a traceback from ``threading._shutdown``.  With another thread still running (not
    a daemon), or under a profiler or tracer (``python -m cProfile``, coverage: they write
    their data as the interpreter ends), the process ends the usual way.
    """
    if status != 130:  # after Ctrl-C every clean-up has run in the command's own finally blocks
        others = [t for t in threading.enumerate() if t is not threading.main_thread()]
        watched = sys.getprofile() is not None or sys.gettrace() is not None  # cProfile, coverage
        if watched or any(t.is_alive() and not t.daemon for t in others):
            sys.exit(status)
        atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):  # a closed pipe (`| head`), a closed file
            stream.flush()
    os._exit(status)


def _plug_closed_streams() -> None:
    """Give a standard stream that was closed when ffopt started (``ffopt run cfg >&-``)
    /dev/null: Python leaves ``sys.stdout`` None there (every print failed), and the next
    file opened would take its descriptor, so that anything written to the stream (HDF5's or
    LLVM's own messages) would land in that file."""
    for fd, name, mode in ((0, "stdin", "r"), (1, "stdout", "w"), (2, "stderr", "w")):
        try:
            os.fstat(fd)
        except OSError:
            os.open(os.devnull, os.O_RDWR)  # the lowest free descriptor: this one
        if getattr(sys, name) is None:
            setattr(sys, name, open(fd, mode, closefd=False))


def main() -> None:
    """The ``ffopt`` command; ends the process as soon as the command is done
    (:func:`_end_process`)."""
    _plug_closed_streams()
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _interrupt_once)  # not where the shell ignores it (`&`)
    try:
        app()
    except SystemExit as exc:
        _end_process(_exit_status(exc.code))
    except OSError as exc:  # typer's own output (--help, a usage error) into a full disk
        with contextlib.suppress(OSError, ValueError):
            print(exc.strerror or exc, file=sys.stderr)
        _end_process(2)
    _end_process(0)
