"""Runs and sweeps as labelled arrays (xarray) and tables (pandas): the optional ``analysis``
extra, imported only when asked for.

Dimensions: ``time`` (per sample; coordinate t [s], with ``sample`` the index k), ``task``
(1-based), ``parameter`` (the basis names), ``level`` (the swept points; its coordinate the
swept values), ``realization`` (0-based, as keyed in the noise streams), ``bound``
(``lower``, ``upper`` of an interval).  Units are in each variable's ``attrs["units"]``.
"""

from __future__ import annotations

import numpy as np

from ffopt.api.results import SIGNAL_UNITS, Run, Sweep, parameter_unit
from ffopt.errors import InputError


def _require(module: str):
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise InputError(f"{module} is not installed; it comes with the analysis extra: "
                         "pip install 'ffopt[analysis]'") from None  # fmt: skip


def _parameter_units(names) -> str:
    return ", ".join(f"{n}: {parameter_unit(n) or '-'}" for n in names)


def run_dataset(run: Run):
    xr = _require("xarray")
    sig, tasks = run.signals, run.tasks
    names = list(run.model.basis_names)
    time, param, task = ("time",), ("time", "parameter"), ("task",)
    theta_units = _parameter_units(names)
    data = {}
    for name, unit in SIGNAL_UNITS.items():
        if name != "t":
            data[name] = (time, getattr(sig, name), {"units": unit})
    data["theta"] = (param, sig.theta, {"units": theta_units, "long_name": "parameter in use"})
    data["task_index"] = (time, sig.task, {"long_name": "0-based task of each sample"})
    for name, unit in (("phi", ""), ("ubar", "N"), ("covariance_diagonal", ""),
                       ("instrument", "")):  # fmt: skip
        value = getattr(sig, name)
        if value is not None:
            data[name] = ((time if value.ndim == 1 else param), value, {"units": unit})
    per_task = ("task", "parameter")
    data["task_theta"] = (per_task, tasks.theta, {"units": theta_units})
    data["task_start"] = (task, tasks.start, {"long_name": "first sample of the task"})
    data["task_rms_error"] = (task, tasks.rms_error, {"units": "m"})
    data["task_max_error"] = (task, tasks.max_error, {"units": "m"})
    data["task_flags"] = (task, tasks.flags, {})
    if run.reference is not None:
        data["task_reference"] = (
            per_task,
            np.asarray(run.reference),
            {"units": theta_units, "long_name": run.reference_name},
        )
        data["task_relative_bias"] = (per_task, run.relative_bias, {"units": "1"})
    model = run.model
    for name in ("theta_true", "theta_projection"):  # theta0 (where it exists), the LS fit
        value = getattr(model, name)
        if value is not None:
            data[name] = (("parameter",), value, {"units": theta_units})
    changes = model.changes or {}
    for name, value in changes.items():  # one row per plant change
        if name in ("plant_num", "plant_den"):
            dims = ("change", f"{name}_coefficient")
        else:
            dims = ("change", "parameter") if value.ndim == 2 else ("change",)
        unit = {"theta_true": theta_units, "crossover_hz": "Hz", "phase_crossover_hz": "Hz",
                "phase_margin_deg": "deg"}.get(name, "")  # fmt: skip
        data[f"change_{name}"] = (dims, value, {"units": unit} if unit else {})
    coords = {
        "time": ("time", sig.t, {"units": "s"}),
        "sample": ("time", np.arange(sig.t.size)),
        "parameter": ("parameter", names),
        "task": ("task", np.arange(1, tasks.count + 1)),
    }
    attrs = {"name": run.name, "estimator": run.estimator, "status": run.status,
             "config": run.config_yaml, "sample_time": run.model.sample_time,
             "noise_variance": run.noise_variance}  # fmt: skip
    return xr.Dataset(data, coords=coords, attrs=attrs)


def run_frame(run: Run):
    pd = _require("pandas")
    names = list(run.model.basis_names)
    columns = {}
    for p, name in enumerate(names):
        columns[f"theta[{name}]"] = run.tasks.theta[:, p]
        if run.reference is not None:
            columns[f"{run.reference_name}[{name}]"] = np.asarray(run.reference)[:, p]
            columns[f"relative_bias[{name}]"] = run.relative_bias[:, p]
    columns["rms_error"] = run.tasks.rms_error
    columns["max_error"] = run.tasks.max_error
    columns["flags"] = run.tasks.flags
    index = pd.Index(np.arange(1, run.tasks.count + 1), name="task")
    return pd.DataFrame(columns, index=index)


def _level_coordinate(sweep: Sweep):
    values = sweep.values
    return values if values.dtype.kind == "f" else np.array([str(v) for v in values])


def sweep_dataset(sweep: Sweep):
    xr = _require("xarray")
    names = list(sweep.basis_names)
    units = _parameter_units(names)
    full = ("level", "realization", "task", "parameter")
    stat = ("level", "task", "parameter")
    data = {
        "theta": (full, sweep.theta, {"units": units}),
        "rms_error": (full[:3], sweep.rms_error, {"units": "m"}),
        "failed_at": (full[:2], sweep.failed_at, {"long_name": "first non-finite sample, -1"}),
        "mean": (stat, sweep.mean, {"units": units}),
        "std": (stat, sweep.std, {"units": units}),
        "standard_error": (stat, sweep.standard_error, {"units": units}),
        "mean_interval": ((*stat, "bound"), sweep.mean_interval,
                          {"units": units, "long_name": "99.7 % interval of the mean"}),
        "interval": ((*stat, "bound"), sweep.interval,
                     {"units": units, "long_name": "central 99.7 % of the estimates"}),
        "theory": (stat, sweep.theory, {"units": units}),
        "theory_std": (stat, sweep.theory_std, {"units": units}),
        "reference": (stat, sweep.reference, {"units": units,
                                              "long_name": sweep.reference_name}),
        "relative_bias": (stat, sweep.relative_bias, {"units": "1"}),
        "theory_relative_bias": (stat, sweep.theory_relative_bias, {"units": "1"}),
        "rms_error_mean": (("level", "task"), sweep.rms_error_mean, {"units": "m"}),
        "count": (("level",), sweep.count, {}),
    }  # fmt: skip
    level_attrs = {"long_name": sweep.parameter}
    if sweep.noise_sweep:
        level_attrs["units"] = "m^2"
    coords = {
        "level": ("level", _level_coordinate(sweep), level_attrs),
        "noise_variance": ("level", sweep.noise_variance, {"units": "m^2"}),
        "realization": ("realization", np.arange(sweep.theta.shape[1])),
        "task": ("task", np.arange(1, sweep.theta.shape[2] + 1)),
        "parameter": ("parameter", names),
        "bound": ("bound", ["lower", "upper"]),
    }
    attrs = {"name": sweep.name, "estimator": sweep.estimator, "parameter": sweep.parameter,
             "config": sweep.config_yaml, "root_seed": sweep.root_seed,
             "realizations": sweep.realizations, "n_samples": sweep.n_samples}  # fmt: skip
    return xr.Dataset(data, coords=coords, attrs=attrs)


def sweep_frame(sweep: Sweep):
    pd = _require("pandas")
    n_levels, _, n_tasks, n_a = sweep.theta.shape
    names = list(sweep.basis_names)
    level, task, param = np.meshgrid(np.arange(n_levels), np.arange(n_tasks), np.arange(n_a),
                                     indexing="ij")  # fmt: skip
    level, task, param = level.ravel(), task.ravel(), param.ravel()
    index = pd.MultiIndex.from_arrays(
        [_level_coordinate(sweep)[level], task + 1, np.array(names, dtype=object)[param]],
        names=[sweep.parameter, "task", "parameter"],
    )

    def flat(a):
        return np.asarray(a).reshape(n_levels * n_tasks * n_a, *np.asarray(a).shape[3:])

    columns = {
        "mean": flat(sweep.mean),
        "mean_lower": flat(sweep.mean_interval[..., 0]),
        "mean_upper": flat(sweep.mean_interval[..., 1]),
        "std": flat(sweep.std),
        "theory": flat(sweep.theory),
        "theory_std": flat(sweep.theory_std),
        "reference": flat(sweep.reference),
        "relative_bias": flat(sweep.relative_bias),
        "theory_relative_bias": flat(sweep.theory_relative_bias),
        "rms_error_mean": sweep.rms_error_mean[level, task],
        "count": sweep.count[level],
    }
    return pd.DataFrame(columns, index=index)
