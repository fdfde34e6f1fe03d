"""Result tables as plain rows (title, columns, rows of strings), shared by the terminal (rich,
in the CLI) and the HTML report.  Pure numpy: no I/O, no rendering."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ffopt.schema import DIGITS_LIMIT


@dataclass(frozen=True)
class TableData:
    title: str
    columns: list[str]
    rows: list[list[str]]
    notes: tuple[str, ...] = ()


def parameter_units(basis_names) -> str | None:
    """The parameters' units for a table header ("kg" or "kg, kg s^2"), None when a basis
    function has none (an explicit coefficient list)."""
    from ffopt.feedforward.basis import PARAMETER_UNITS

    units = [PARAMETER_UNITS.get(str(n)) for n in basis_names]
    return ", ".join(units) if units and all(units) else None


def html_table(data: TableData) -> str:
    """``data`` as a small HTML table (title, header, rows, notes): a notebook's view of a run
    or sweep (``_repr_html_``)."""
    from html import escape

    head = "".join(f"<th>{escape(c)}</th>" for c in data.columns)
    body = "".join("<tr>" + "".join(f"<td>{escape(v)}</td>" for v in row) + "</tr>"
                   for row in data.rows)  # fmt: skip
    notes = "".join(f"<p><i>note</i>: {escape(n)}</p>" for n in data.notes)
    return (
        f"<div><b>{escape(data.title)}</b><table><thead><tr>{head}</tr></thead>"
        f"<tbody>{body}</tbody></table>{notes}</div>"
    )


def format_values(values) -> str:
    """Comma-separated values to 8 significant digits."""
    return ", ".join(f"{v:.8g}" for v in np.atleast_1d(values))


def bias_text(value: float, truth: float) -> str:
    """The bias of ``value``: relative (``value / truth - 1``), or absolute where the true
    value is exactly zero (marked ``abs``)."""
    if truth == 0.0:
        return f"{value - truth:+.3e} abs"
    return f"{value / truth - 1:+.3e}"


def percent_text(value: float, truth: float) -> str:
    """The relative bias as a reader quotes it: percent to 3 significant digits (``-7.05 %``,
    ``+0.000300 %``); absolute where the true value is exactly zero.  The tables keep
    :func:`bias_text`'s four digits."""
    if truth == 0.0:
        return f"{value - truth:+.3g} (absolute; the reference is 0)"
    return _percent(value / truth - 1.0)


def _percent(relative: float) -> str:
    percent = 100.0 * relative
    return "0 %" if percent == 0.0 else f"{percent:+#.3g} %"


def cell_percent(cell: str) -> str:
    """A table's relative-bias cell (:func:`bias_text`) in percent, as :func:`percent_text`."""
    number, *rest = cell.split()
    if rest or number in ("-", "n/a"):
        return cell
    return _percent(float(number))


def counted(n: int, thing: str, plural: str | None = None) -> str:
    """``1 task``, ``3 tasks`` (``plural`` where adding an s is wrong)."""
    return f"{n} {thing if n == 1 else plural or thing + 's'}"


def relative_bias(values: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """``values / truth - 1``, NaN where the true value is exactly zero."""
    truth = np.asarray(truth, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(truth != 0.0, values / np.where(truth != 0.0, truth, 1.0) - 1.0, np.nan)


#: A per-task table lists every task up to this many; beyond, the first and last
#: :data:`TABLE_ENDS` (a run of 200,000 tiny tasks printed 200,000 rows, 114 s and 0.5 GB).
MAX_TABLE_TASKS = 200
TABLE_ENDS = 10
#: Tasks named one by one in a note; beyond, the first few and how many more.
NAMED_TASKS = 10

FLAG_MESSAGES = (
    (1, "Phi'Phi (Z'Phi for IV) singular or badly conditioned (no excitation): previous "
        "estimate kept"),
    (2, "the initial window is still open (no excitation yet)"),
    (4, "the output-error iterations did not converge (the best point found kept)"),
)  # fmt: skip


def _tasks_note(tasks: np.ndarray, text: str) -> list[str]:
    """``task j: text`` for a few tasks, one line naming the first ones and the count for
    many."""
    if tasks.size <= NAMED_TASKS:
        return [f"task {j + 1}: {text}" for j in tasks]
    first = ", ".join(str(j + 1) for j in tasks[:NAMED_TASKS])
    return [f"tasks {first} and {tasks.size - NAMED_TASKS} more: {text}"]


def task_table(title: str, theta: np.ndarray, reference: np.ndarray | None,
               rms_error: np.ndarray, max_error: np.ndarray, flags: np.ndarray | None = None,
               reference_name: str = "theta0",
               condition: np.ndarray | None = None,
               basis_names: tuple[str, ...] = ()) -> TableData:  # fmt: skip
    """Per task: theta (n_tasks, n_a), the reference for the bias ((n_a,) theta0, or per task
    (n_tasks, n_a), e.g. the noise-free estimate), relative bias, RMS and max error.  Above
    :data:`MAX_TABLE_TASKS` tasks only the first and last :data:`TABLE_ENDS` are rows (the
    file holds every task)."""
    rows, notes = [], []
    n_tasks = theta.shape[0]
    if reference is not None:
        reference = np.broadcast_to(reference, theta.shape)
    shown = list(range(n_tasks))
    if n_tasks > MAX_TABLE_TASKS:
        shown = [*range(TABLE_ENDS), *range(n_tasks - TABLE_ENDS, n_tasks)]
    for j in shown:
        if n_tasks > MAX_TABLE_TASKS and j == n_tasks - TABLE_ENDS:
            rows.append(["...", f"({n_tasks - 2 * TABLE_ENDS} tasks)", "", "", "", ""])
        bias = (
            ", ".join(bias_text(v, t) for v, t in zip(theta[j], reference[j], strict=True))
            if reference is not None
            else "-"
        )
        truth = format_values(reference[j]) if reference is not None else "-"
        rows.append([str(j + 1), format_values(theta[j]), truth, bias, f"{rms_error[j]:.3e}",
                     f"{max_error[j]:.3e}"])  # fmt: skip
    if n_tasks > MAX_TABLE_TASKS:
        notes.append(f"{n_tasks} tasks: the first and last {TABLE_ENDS} shown; the result file "
                     "holds every one (ffopt.read(FILE).tasks)")  # fmt: skip
    flags = np.zeros(n_tasks, dtype=np.int64) if flags is None else np.asarray(flags, np.int64)
    for bit, text in FLAG_MESSAGES:
        notes += _tasks_note(np.flatnonzero(flags & bit), text)
    kappa = np.full(n_tasks, np.nan) if condition is None else np.asarray(condition, float)
    for j in np.flatnonzero(kappa > DIGITS_LIMIT)[:NAMED_TASKS]:
        notes.append(f"task {j + 1}: the normal (IV) matrix has condition {kappa[j]:.1e}: the "
                     f"estimate keeps about {max(16 - np.log10(kappa[j]), 0):.0f} significant "
                     "digits")  # fmt: skip
    ill = int(np.sum(kappa > DIGITS_LIMIT))
    if ill > NAMED_TASKS:
        notes.append(f"and {ill - NAMED_TASKS} more tasks whose normal (IV) matrix keeps fewer "
                     "than 6 significant digits")  # fmt: skip
    units = parameter_units(basis_names)
    unit = f" [{units}]" if units else ""
    columns = ["task", f"theta{unit}", f"{reference_name}{unit}", "relative bias",
               "RMS error [m]", "max error [m]"]  # fmt: skip
    return TableData(title, columns, rows, tuple(notes))


def _statistic_cells(mean, interval, theory, truth, rms, sd, theory_sd) -> list[str]:
    """MC mean +- half-width of its 99.7 % interval, theory, both relative biases, both
    standard deviations, RMS."""
    half = (interval[1] - interval[0]) / 2
    finite = bool(np.isfinite(theory))
    return [
        f"{mean:.7g} ± {half:.1e}",
        f"{theory:.7g}" if finite else "n/a",
        bias_text(mean, truth),
        bias_text(theory, truth) if finite else "n/a",
        f"{sd:.3e}",
        f"{theory_sd:.3e}" if np.isfinite(theory_sd) else "n/a",
        f"{rms:.3e}",
    ]


STAT_COLUMNS = ["MC mean ± 99.7 %", "theory", "MC bias", "theory bias", "MC sd", "theory sd",
                "RMS error [m]"]  # fmt: skip


def level_table(title: str, mean: np.ndarray, mean_interval: np.ndarray, theory: np.ndarray,
                reference: np.ndarray, rms_error: np.ndarray, names: list[str],
                std: np.ndarray, theory_std: np.ndarray) -> TableData:  # fmt: skip
    """One noise level, a row per task (and parameter): arrays (n_tasks, n_a[, 2]); biases
    against ``reference`` (n_tasks, n_a): theta0, or the noise-free estimate."""
    many = len(names) > 1
    rows = []
    for j in range(mean.shape[0]):
        for p, name in enumerate(names):
            cells = _statistic_cells(mean[j, p], mean_interval[j, p], theory[j, p],
                                     reference[j, p], rms_error[j], std[j, p],
                                     theory_std[j, p])  # fmt: skip
            rows.append([str(j + 1) if p == 0 else "", *([name] if many else []), *cells])
    return TableData(title, ["task", *(["parameter"] if many else []), *STAT_COLUMNS], rows)


def sweep_table(title: str, labels: list[str], count: np.ndarray, mean: np.ndarray,
                mean_interval: np.ndarray, theory: np.ndarray, reference: np.ndarray,
                rms_error: np.ndarray, std: np.ndarray, theory_std: np.ndarray,
                column: str = "noise variance [m²]") -> TableData:  # fmt: skip
    """One task, a row per swept point (and parameter): arrays (L, n_a[, 2]) and (L,); biases
    against ``reference`` (L, n_a); ``labels`` the points' values, headed ``column``."""
    rows = []
    for i, label in enumerate(labels):
        for p in range(mean.shape[1]):
            cells = _statistic_cells(mean[i, p], mean_interval[i, p], theory[i, p],
                                     reference[i, p], rms_error[i], std[i, p],
                                     theory_std[i, p])  # fmt: skip
            first = p == 0
            rows.append([label if first else "", str(int(count[i])) if first else "",
                         *cells])  # fmt: skip
    return TableData(title, [column, "n", *STAT_COLUMNS], rows)


def sweep_summary(sweep, task: int = -1) -> TableData:
    """A sweep's table (an :class:`ffopt.Sweep`, or the report's view of one): a row per point
    and parameter, the estimate after ``task``."""
    n_tasks = sweep.mean.shape[1]
    title = f"{sweep.name}: {sweep.how}, estimate after task {task % n_tasks + 1}"
    column = "noise variance [m²]" if sweep.noise_sweep else sweep.parameter
    return sweep_table(title, sweep.labels, sweep.count, sweep.mean[:, task],
                       sweep.mean_interval[:, task], sweep.theory[:, task],
                       sweep.reference[:, task], sweep.rms_error_mean[:, task],
                       sweep.std[:, task], sweep.theory_std[:, task], column)  # fmt: skip
