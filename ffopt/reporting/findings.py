"""What the results show, in sentences generated from the data: the report's opening section
(definitions in docs/theory.md §8).

Estimates and RMS errors are formatted exactly as in the report's tables
(:mod:`ffopt.result_tables`), so a reader can find them there (estimates to 8 significant
digits, RMS errors to 4); relative biases are quoted in percent to 3 significant digits, as a
reader quotes them (the tables keep 4 digits).  Pure numpy: no I/O, no rendering.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ffopt.reporting.data import RunData, SweepData
from ffopt.result_tables import cell_percent, counted, format_values, percent_text

#: A run has converged when every parameter stays within this relative distance of the final
#: reference until the end of the run.
CONVERGENCE_TOLERANCE = 0.01


@dataclass(frozen=True)
class Finding:
    """One input's findings: its name, what it is, and the sentences."""

    subject: str
    kind: str  # "run", "sweep" or "comparison"
    sentences: tuple[str, ...]

    def __str__(self) -> str:
        return f"{self.subject} ({self.kind}): " + " ".join(self.sentences)


def _parameter(names: list[str], p: int) -> str:
    return names[p] if p < len(names) else f"theta{p + 1}"


def _reference_word(name: str) -> str:
    return {"theta0": "θ0", "theta (noise-free)": "the noise-free estimate"}.get(name, name)


def _final_reference(name: str) -> str:
    """What convergence is measured against: θ0, or the final noise-free estimate."""
    return {"theta0": "θ0", "theta (noise-free)": "the final noise-free estimate"}.get(
        name, f"the final {name}"
    )


def run_findings(run: RunData) -> Finding:
    """Final estimate against theta0 (or the noise-free estimate), its relative bias, the RMS
    error of the last task, and the convergence time."""
    result = run.result
    theta = run.tasks["theta"]
    n_tasks = theta.shape[0]
    reference, name = run.reference
    word = _reference_word(name)
    changes = ""
    if run.changes is not None:
        times = len(run.changes[0])
        changes = f", the plant changes {'once' if times == 1 else f'{times} times'}"
    sentences = [f"{run.how}, noise variance {run.noise_variance:g}, "
                 f"{counted(n_tasks, 'task')}{changes}."]  # fmt: skip
    if result.status != "ok":
        k = result.failed_at
        sentences.append(f"The run diverged at sample {k} (t = {run.t[k]:.6g} s); the numbers "
                         "below are of the samples before.")  # fmt: skip
    final = theta[-1]
    what = (f"Final estimate after task {n_tasks}" if run.estimates
            else "Feedforward parameter (fixed: not estimated)")  # fmt: skip
    if reference is None:
        sentences.append(f"{what}: {format_values(final)} (no θ0 "
                         "and no noise-free reference for a bias).")  # fmt: skip
    else:
        ref = np.broadcast_to(reference, theta.shape)[-1]
        parts = [f"{_parameter(run.basis_names, p)} {format_values(final[p])} against "
                 f"{word} {format_values(ref[p])} (relative bias {percent_text(final[p], ref[p])})"
                 for p in range(final.size)]  # fmt: skip
        sentences.append(f"{what}: {'; '.join(parts)}.")
    loop = _conditional_stability(run.result.model)
    if loop:
        sentences.append(loop)
    sentences.append(f"RMS positioning error of the last task: {run.tasks['rms_error'][-1]:.3e}"
                     f" m (task 1: {run.tasks['rms_error'][0]:.3e} m).")  # fmt: skip
    with warnings.catch_warnings():  # the sentence below says it in the report's words
        warnings.simplefilter("ignore", UserWarning)
        times = result.convergence_time(CONVERGENCE_TOLERANCE)
    if times is not None and run.estimates:  # a fixed parameter does not converge
        sentences.append(_convergence_sentence(run, times, _final_reference(name)))
    return Finding(run.name, "run", tuple(sentences))


def _conditional_stability(model) -> str:
    """A sentence for a conditionally stable loop (from the stored margins), else ""."""
    from ffopt.lti import conditional_stability_text, lower_gain_margins

    frequencies, gains = model.phase_crossovers_hz, model.gain_margins_db
    if frequencies is None or gains is None:
        return ""
    lower = lower_gain_margins(frequencies, gains)
    return f"The loop is {conditional_stability_text(lower)}." if lower else ""


def _convergence_sentence(run: RunData, times: np.ndarray, word: str) -> str:
    pct = f"{100 * CONVERGENCE_TOLERANCE:g} %"
    parts = []
    for p, t in enumerate(times):
        who = _parameter(run.basis_names, p) + ": " if times.size > 1 else ""
        if np.isnan(t):
            parts.append(f"{who}not within {pct} of {word} at the end of the run")
        elif t == 0.0:
            parts.append(f"{who}within {pct} of {word} from the start")
        else:
            task = int(np.searchsorted(run.task_start_times, t, side="right"))
            parts.append(f"{who}within {pct} of {word} from t = {t:.4g} s on "
                         f"(task {task})")  # fmt: skip
    return "Convergence: " + "; ".join(parts) + "."


def sweep_findings(sweep: SweepData, task: int = -1) -> Finding:
    """The range of the Monte Carlo relative bias over the swept points (the estimate after the
    last task, as in the report's table), and where the theory lies outside the 99.7 %
    interval of the Monte Carlo mean."""
    n_points, n_real, n_tasks, n_a = sweep.theta.shape
    what = "noise levels" if sweep.noise_sweep else f"values of {sweep.parameter}"
    labels = [f"noise variance {v}" if sweep.noise_sweep else f"{sweep.parameter} = {v}"
              for v in sweep.labels]  # fmt: skip
    after = f"after task {task % n_tasks + 1}"
    sentences = [f"{n_points} {what} × {counted(n_real, 'realization')}, {sweep.how}; "
                 f"biases against {sweep.reference_label}."]  # fmt: skip
    bias = sweep.result.relative_bias[:, task]  # (L, n_a) as stored: mean / reference - 1
    for p in range(n_a):
        who = _parameter(sweep.basis_names, p)
        column = bias[:, p]
        finite = np.flatnonzero(np.isfinite(column))
        if finite.size == 0:
            sentences.append(f"{who}: no relative bias ({_why_no_bias(sweep, task, p)}).")
            continue
        lo = finite[np.argmin(column[finite])]
        hi = finite[np.argmax(column[finite])]
        low = percent_text(sweep.mean[lo, task, p], sweep.reference[lo, task, p])
        high = percent_text(sweep.mean[hi, task, p], sweep.reference[hi, task, p])
        sentences.append(f"Relative bias of {who} {after} (MC mean): from {low} "
                         f"({labels[lo]}) to {high} ({labels[hi]}).")  # fmt: skip
    sentences.append(_theory_sentence(sweep, task, after, labels))
    diverged = int(np.sum(sweep.count < n_real)) if sweep.count.size else 0
    if diverged:
        lost = int(n_points * n_real - np.sum(sweep.count))
        sentences.append(f"{counted(lost, 'realization')} diverged at "
                         f"{counted(diverged, 'point')} and {'is' if lost == 1 else 'are'} "
                         "excluded.")  # fmt: skip
    return Finding(sweep.name, "sweep", tuple(sentences))


def _why_no_bias(sweep: SweepData, task: int, p: int) -> str:
    """Why no point has a finite relative bias: no realization stayed finite, or the
    reference is zero (or not finite)."""
    if sweep.count.size and not np.any(sweep.count > 0):
        return "every realization diverged"
    if not np.any(np.isfinite(sweep.mean[:, task, p])):
        return "no finite Monte Carlo mean"
    return "the reference is zero"


def _theory_sentence(sweep: SweepData, task: int, after: str, labels: list[str]) -> str:
    theory = sweep.theory[:, task]  # (L, n_a)
    if not np.any(np.isfinite(theory)):
        return ("No bias theory applies to this sweep (it exists for batch estimation of a "
                "fixed plant).")  # fmt: skip
    outside = sweep.result.theory_outside[:, task]
    compared = int(np.sum(np.isfinite(theory)))
    if not outside.any():
        return (f"The theory lies within the 99.7 % interval of the Monte Carlo mean {after} "
                f"at every point where it applies ({compared} of {theory.size}).")  # fmt: skip
    parts = []
    for i, p in np.argwhere(outside):
        mean = sweep.mean[i, task, p]
        half = (sweep.mean_interval[i, task, p, 1] - sweep.mean_interval[i, task, p, 0]) / 2
        parts.append(f"{labels[i]} ({_parameter(sweep.basis_names, p)}: theory "
                     f"{theory[i, p]:.7g}, MC {mean:.7g} ± {half:.1e})")  # fmt: skip
    return (
        f"The theory lies outside the 99.7 % interval of the Monte Carlo mean {after} at "
        f"{len(parts)} of {compared} points: " + "; ".join(parts) + " (a correct theory falls "
        "outside at 0.3 % of points by chance)."
    )


def comparison_findings(group: list[SweepData]) -> Finding:
    """Sweeps of one experiment by different methods (e.g. LS and IV): relative bias and
    standard deviation of each at the smallest and the largest swept value, the cells of the
    report's comparison table."""
    from ffopt.reporting.summaries import method_comparison

    table = method_comparison(group)
    first, last = group[0].labels[0], group[0].labels[-1]
    sentences = [f"The same experiment estimated by {' and '.join(sw.method for sw in group)} "
                 f"({table.title.split(': ', 1)[1]})."]  # fmt: skip
    column = "noise variance" if group[0].noise_sweep else group[0].parameter
    for label in dict.fromkeys((last, first)):
        rows = [r for r in table.rows if r[0] == label]
        parts = [f"{r[1]} relative bias {cell_percent(r[2])}, sd {r[3]}"
                 + (f" ({r[5]}x the Cramér-Rao bound)" if r[5] != "n/a" else "")
                 + f", RMS error {r[6]} m" for r in rows]  # fmt: skip
        sentences.append(f"At {column} {label}: " + "; ".join(parts) + ".")
    return Finding(" vs ".join(sw.name for sw in group), "comparison", tuple(sentences))


def findings(runs: list[RunData], sweeps: list[SweepData]) -> list[Finding]:
    """Every input's findings, runs first, in the order given, then the comparisons of
    methods."""
    from ffopt.reporting.summaries import comparison_groups

    out = [run_findings(r) for r in runs] + [sweep_findings(s) for s in sweeps]
    return out + [comparison_findings(g) for g in comparison_groups(sweeps)]


def headline(runs: list[RunData], sweeps: list[SweepData]) -> str:
    """One sentence of what the data say, the report's first line: the comparison of methods
    at the largest swept value (where noise matters most), else a sweep's bias range, else a
    run's final estimate against its reference."""
    from ffopt.reporting.summaries import comparison_groups

    groups = comparison_groups(sweeps)
    if groups:
        group = groups[0]
        last = group[0].labels[-1]
        where = (
            f"noise variance {last} m²"
            if group[0].noise_sweep
            else f"{group[0].parameter} = {last}"
        )
        name = _parameter(group[0].basis_names, 0)
        parts = [f"{sw.method} {percent_text(sw.mean[-1, -1, 0], sw.reference[-1, -1, 0])}"
                 for sw in group]  # fmt: skip
        return (
            f"At {where}, the relative bias of {name} after the last task is "
            + ", ".join(parts)
            + " (Monte Carlo means)."
        )
    if sweeps:
        sw = sweeps[0]
        bias = sw.result.relative_bias[:, -1, 0]
        finite = np.flatnonzero(np.isfinite(bias))
        if finite.size:
            lo, hi = finite[np.argmin(bias[finite])], finite[np.argmax(bias[finite])]
            low = percent_text(sw.mean[lo, -1, 0], sw.reference[lo, -1, 0])
            high = percent_text(sw.mean[hi, -1, 0], sw.reference[hi, -1, 0])
            span = low if lo == hi else f"between {low} and {high}"
            points = counted(len(sw.labels), "noise level" if sw.noise_sweep else "swept value")
            return (f"{sw.name}: the relative bias of {_parameter(sw.basis_names, 0)} after the "
                    f"last task is {span} over {points}.")  # fmt: skip
    if runs:
        run = runs[0]
        reference, name = run.reference
        final = run.tasks["theta"][-1]
        who = _parameter(run.basis_names, 0)
        if reference is None or not run.estimates:
            return f"{run.name}: {who} ends at {format_values(final[:1])}."
        ref = np.broadcast_to(reference, run.tasks["theta"].shape)[-1]
        return (
            f"{run.name}: {who} ends at {format_values(final[:1])}, "
            f"{percent_text(final[0], ref[0])} from {_reference_word(name)}."
        )
    return ""
