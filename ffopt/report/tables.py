"""The report's tables as plain rows, shared by the HTML page and the terminal."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ffopt.report.data import RunData, SweepData


@dataclass(frozen=True)
class TableData:
    title: str
    columns: list[str]
    rows: list[list[str]]


def _fmt(values) -> str:
    return ", ".join(f"{v:.7g}" for v in np.atleast_1d(values))


def run_table(run: RunData) -> TableData:
    truth = run.theta_true
    rows = []
    for j in range(run.tasks["theta"].shape[0]):
        theta = run.tasks["theta"][j]
        rows.append([
            str(j + 1),
            _fmt(theta),
            _fmt(truth) if truth is not None else "-",
            ", ".join(f"{b:+.3e}" for b in theta / truth - 1) if truth is not None else "-",
            f"{run.tasks['rms_error'][j]:.3e}",
            f"{run.tasks['max_error'][j]:.3e}",
        ])  # fmt: skip
    title = f"{run.name}: {run.mode}, noise variance {run.noise_variance:g}"
    columns = ["task", "theta", "theta0", "relative bias", "RMS error [m]", "max error [m]"]
    return TableData(title, columns, rows)


def sweep_table(sweep: SweepData, task: int = -1) -> TableData:
    truth = sweep.theta_true
    n_tasks = sweep.mean.shape[1]
    rows = []
    for i, level in enumerate(sweep.noise_variance):
        for p in range(sweep.mean.shape[2]):
            mean = sweep.mean[i, task, p]
            lo, hi = sweep.mean_interval[i, task, p]
            theory = sweep.theory[i, task, p]
            rows.append([
                f"{level:.3g}" if p == 0 else "",
                str(int(sweep.count[i])) if p == 0 else "",
                f"{mean:.6f} ± {(hi - lo) / 2:.1e}",
                f"{theory:.6f}" if np.isfinite(theory) else "n/a",
                f"{mean / truth[p] - 1:+.3e}",
                f"{theory / truth[p] - 1:+.3e}" if np.isfinite(theory) else "n/a",
                f"{sweep.rms_error_mean[i, task]:.2e}" if p == 0 else "",
            ])  # fmt: skip
    title = f"{sweep.name}: {sweep.mode}, estimate after task {task % n_tasks + 1}"
    columns = ["noise var. [m²]", "n", "MC mean ± 99.7 %", "theory", "MC bias", "theory bias",
               "RMS [m]"]  # fmt: skip
    return TableData(title, columns, rows)


def config_summary(data: RunData | SweepData) -> list[tuple[str, str]]:
    c = data.config
    plant = c["plant"]
    plant_text = (
        f"mass {plant['mass']} kg"
        if plant["kind"] == "mass"
        else f"{plant['kind']} num {plant.get('num')} den {plant.get('den')}"
    )
    fb = c["feedback"]
    fb_text = (
        "none (open loop)"
        if fb["kind"] == "none"
        else f"{fb['kind']} num {fb.get('num')} den {fb.get('den')}"
    )
    est = c["estimator"]
    est_text = est["mode"] + (
        f", lambda {est['forgetting']}, p0 {est['initial_covariance']}"
        if est["mode"] == "online"
        else ""
    )
    ref = c["reference"]
    lim = ref["limits"]
    ff = c["feedforward"]
    return [
        ("file", str(data.path)),
        ("sample time", f"{c['sample_time']} s, {c['tasks']} tasks, seed {c['seed']}"),
        ("plant", plant_text),
        ("feedback", fb_text),
        (
            "feedforward",
            f"basis {ff['basis']}, shaper {ff['shaper']}, theta_init {ff['theta_init']}",
        ),
        (
            "reference",
            f"{ref['distance']} m moves, v {lim['velocity']}, a {lim['acceleration']}, "
            f"j {lim['jerk']}, s {lim['snap']}, dwell {ref['dwell']} s",
        ),
        ("noise variance", str(c["noise"]["variance"])),
        ("estimator", est_text),
    ]
