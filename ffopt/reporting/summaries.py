"""The report's tables (built by :mod:`ffopt.result_tables`) and the summary of each input."""

from __future__ import annotations

import numpy as np

from ffopt.reporting.data import RunData, SweepData
from ffopt.result_tables import TableData, bias_text, task_table


def run_table(run: RunData) -> TableData:
    title = f"{run.name}: {run.how}, noise variance {run.noise_variance:g}"
    t = run.tasks
    reference, name = run.reference
    return task_table(title, t["theta"], reference, t["rms_error"], t["max_error"],
                      t.get("flags"), name, t.get("condition"), run.basis_names)  # fmt: skip


def config_summary(data: RunData | SweepData) -> list[tuple[str, str]]:
    """The report's inputs: what each part of the experiment said of itself when the result
    was written (``Model.descriptions``, ``description``), and the config's plain numbers."""
    c = data.config
    described = data.result.model.descriptions
    ff = c["feedforward"]
    return [
        ("file", str(data.path) if data.path is not None else "(not saved)"),
        ("sample time", f"{c['sample_time']} s, {c['tasks']} tasks, seed {c['seed']}"),
        ("plant", described.get("plant_description", "")),
        ("feedback", described.get("feedback_description", "")),
        (
            "feedforward",
            f"basis {ff['basis']}, shaper {ff['shaper']}, theta_init {ff['theta_init']}",
        ),
        ("reference", described.get("reference_description", "")),
        ("noise variance", _noise_text(data)),
        ("estimator", data.result.description.get("estimator_description", "")),
    ]


def _noise_text(data: RunData | SweepData) -> str:
    if isinstance(data, RunData):
        return str(data.config["noise"]["variance"])
    count = f"{data.theta.shape[1]} realizations each"
    if data.noise_sweep:
        v = data.noise_variance
        return f"{v.size} levels {v.min():.3g} .. {v.max():.3g}, {count}"
    return (f"{data.noise_variance[0]:.3g}; swept {data.parameter} over "
            f"{', '.join(data.labels)}, {count}")  # fmt: skip


def comparison_groups(sweeps: list[SweepData]) -> list[list[SweepData]]:
    """Sweeps of the same experiment with different estimation methods, two or more each."""
    groups: dict[str, list[SweepData]] = {}
    for sw in sweeps:
        groups.setdefault(sw.result.experiment_key, []).append(sw)
    return [g for g in groups.values() if len({sw.method for sw in g}) > 1]


def method_comparison(group: list[SweepData], task: int = -1, p: int = 0) -> TableData:
    """Per noise level and method: relative bias, spread (Monte Carlo and theory), the spread
    over the Cramer-Rao bound (where the sweep stored one), RMS error."""
    n_tasks = group[0].mean.shape[1]
    name = group[0].basis_names[p] if group[0].basis_names else f"theta{p + 1}"
    title = (f"{' vs '.join(sw.method for sw in group)}: {name} after task "
             f"{task % n_tasks + 1}")  # fmt: skip
    rows = []
    for sw in group:
        for i, label in enumerate(sw.labels):
            bias = bias_text(sw.mean[i, task, p], sw.reference[i, task, p])
            theory_sd = sw.theory_std[i, task, p]
            efficiency = getattr(sw.result, "efficiency", None)
            ratio = np.nan if efficiency is None else float(efficiency[i, task, p])
            rows.append([label, sw.method, bias, f"{sw.std[i, task, p]:.3e}",
                         f"{theory_sd:.3e}" if np.isfinite(theory_sd) else "n/a",
                         f"{ratio:.3g}" if np.isfinite(ratio) else "n/a",
                         f"{sw.rms_error_mean[i, task]:.3e}", sw.x[i]])  # fmt: skip
    rows.sort(key=lambda r: (r[-1], r[1]))
    rows = [r[:-1] for r in rows]
    column = "noise variance [m²]" if group[0].noise_sweep else group[0].parameter
    columns = [
        column,
        "method",
        "relative bias",
        "sd",
        "sd (theory)",
        "sd / bound",
        "RMS error [m]",
    ]
    return TableData(title, columns, rows)
