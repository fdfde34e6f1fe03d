"""The report's tables (built by :mod:`ffopt.result_tables`) and the summary of each input."""

from __future__ import annotations

from ffopt.report.data import RunData, SweepData
from ffopt.result_tables import TableData, sweep_table, task_table


def run_table(run: RunData) -> TableData:
    title = f"{run.name}: {run.mode}, noise variance {run.noise_variance:g}"
    t = run.tasks
    return task_table(title, t["theta"], run.theta_true, t["rms_error"], t["max_error"],
                      t.get("flags"))  # fmt: skip


def sweep_summary(sweep: SweepData, task: int = -1) -> TableData:
    n_tasks = sweep.mean.shape[1]
    title = f"{sweep.name}: {sweep.mode}, estimate after task {task % n_tasks + 1}"
    return sweep_table(title, sweep.noise_variance, sweep.count, sweep.mean[:, task],
                       sweep.mean_interval[:, task], sweep.theory[:, task], sweep.theta_true,
                       sweep.rms_error_mean[:, task])  # fmt: skip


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

    def move_text(m: dict) -> str:
        lim = m.get("limits") or ref["limits"]
        dwell = m.get("dwell", ref.get("dwell"))
        return (f"{m['distance']} m, v {lim['velocity']}, a {lim['acceleration']}, "
                f"j {lim['jerk']}, s {lim['snap']}, dwell {dwell} s")  # fmt: skip

    moves = ref.get("moves") or [{"distance": ref.get("distance")}]
    ref_text = "; ".join(move_text(m) for m in moves)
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
        ("reference", ("moves " if len(moves) > 1 else "moves of ") + ref_text),
        (
            "noise variance",
            str(c["noise"]["variance"])
            if isinstance(data, RunData)
            else f"{data.noise_variance.size} levels {data.noise_variance.min():.3g} .. "
            f"{data.noise_variance.max():.3g}, {data.theta.shape[1]} realizations each",
        ),
        ("estimator", est_text),
    ]
