"""Runs and sweeps as labelled arrays (xarray) and tables (pandas): the optional ``analysis``
extra, imported only when asked for.

Dimensions: ``time`` (per sample; coordinate t [s], with ``sample`` the index k), ``task``
(1-based), ``parameter`` (the basis names), ``level`` (the swept points; its coordinate the
swept values), ``realization`` (0-based, as keyed in the noise streams), ``bound``
(``lower``, ``upper`` of an interval).  Units are in each variable's ``attrs["units"]``.
"""

from __future__ import annotations

import numpy as np

from ffopt.errors import InputError
from ffopt.feedforward.basis import PARAMETER_UNITS
from ffopt.schema import GROUPS


def _require(module: str):
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise InputError(f"{module} is not installed; it comes with the analysis extra: "
                         "pip install 'ffopt[analysis]'") from None  # fmt: skip


def _parameter_units(names) -> str:
    """A theta variable's ``units``: the parameters' one unit (``kg``) when they share it;
    otherwise each by name (``acceleration: kg, snap: kg s^2``), as the ``parameter_units``
    coordinate also holds them one per parameter."""
    units = [PARAMETER_UNITS.get(n) or "-" for n in names]
    if len(set(units)) == 1:
        return units[0] if units[0] != "-" else ""
    return ", ".join(f"{n}: {u}" for n, u in zip(names, units, strict=True))


def _unit_coordinate(names) -> tuple:
    return ("parameter", [PARAMETER_UNITS.get(n) or "" for n in names],
            {"long_name": "unit of each parameter"})  # fmt: skip


#: The dimensions (and coordinates) of the labelled forms.
DIMENSIONS = frozenset({"time", "parameter", "task", "level", "realization", "bound", "curve",
                        "change"})  # fmt: skip


def _variables(groups: dict[str, dict], main: str, theta_units: str) -> dict:
    """Every stored dataset of the result schema as an xarray variable: those of the ``main``
    group under their name, the others (and a name that is a dimension's) under their HDF5
    path (``tasks/theta``, ``signals/task``); dimensions
    as the schema names them (a coefficient axis per dataset), units in ``attrs``."""
    data = {}
    for group, arrays in groups.items():
        for d in GROUPS[group]:
            value = arrays.get(d.name)
            if value is None:
                continue
            value = np.asarray(value)
            if value.dtype.kind in "OSU" and value.ndim == 0:  # text: an attribute instead
                continue
            dims = tuple(f"coefficient:{d.path}" if dim == "coefficient" else dim
                         for dim in d.dims)[len(d.dims) - value.ndim:]  # fmt: skip
            unit = theta_units if d.unit == "theta" else d.unit
            attrs = {"long_name": d.meaning, **({"units": unit} if unit else {})}
            own = group == main and d.name not in DIMENSIONS  # signals/task is not the axis
            data[d.name if own else d.path] = (dims, value, attrs)
    return data


def run_dataset(run):
    xr = _require("xarray")
    sig, tasks = run.signals, run.tasks
    names = list(run.model.basis_names)
    theta_units = _parameter_units(names)
    groups = {"signals": sig.arrays, "tasks": tasks.arrays, "model": run.model.arrays,
              "model/changes": run.model.changes or {}}  # fmt: skip
    data = _variables(groups, "signals", theta_units)
    data.pop("t")  # the time coordinate
    if run.reference is not None:  # derived from the datasets (Run.reference, relative_bias)
        data["reference"] = (
            ("task", "parameter"),
            np.asarray(run.reference),
            {"units": theta_units, "long_name": run.reference_name},
        )
        data["relative_bias"] = (
            ("task", "parameter"),
            run.relative_bias,
            {"units": "1", "long_name": "theta / reference - 1"},
        )
    coords = {
        "time": ("time", sig.t, {"units": "s"}),
        "sample": ("time", np.arange(sig.t.size)),
        "parameter": ("parameter", names),
        "parameter_units": _unit_coordinate(names),
        "task": ("task", np.arange(1, tasks.count + 1)),
    }
    attrs = {"name": run.name, "estimator": run.estimator, "status": run.status,
             "config": run.config_yaml, "sample_time": run.model.sample_time,
             "noise_variance": run.noise_variance}  # fmt: skip
    return xr.Dataset(data, coords=coords, attrs=attrs)


def run_frame(run):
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


def _level_coordinate(sweep):
    values = sweep.values
    return values if values.dtype.kind == "f" else np.array([str(v) for v in values])


def sweep_dataset(sweep):
    xr = _require("xarray")
    names = list(sweep.basis_names)
    groups = {"sweep": sweep.arrays, "model": sweep.model.arrays}
    data = _variables(groups, "sweep", _parameter_units(names))
    for coordinate in ("values", "noise_variance", "theory_curve_variance"):
        data.pop(coordinate, None)
    level_attrs = {"long_name": sweep.parameter}
    if sweep.noise_sweep:
        level_attrs["units"] = "m^2"
    coords = {
        "level": ("level", _level_coordinate(sweep), level_attrs),
        "noise_variance": ("level", sweep.noise_variance, {"units": "m^2"}),
        "realization": ("realization", np.arange(sweep.theta.shape[1])),
        "task": ("task", np.arange(1, sweep.theta.shape[2] + 1)),
        "parameter": ("parameter", names),
        "parameter_units": _unit_coordinate(names),
        "bound": ("bound", ["lower", "upper"]),
    }
    if sweep.theory_curve_variance is not None:
        coords["curve"] = ("curve", sweep.theory_curve_variance, {"units": "m^2"})
    attrs = {"name": sweep.name, "estimator": sweep.estimator, "parameter": sweep.parameter,
             "config": sweep.config_yaml, "root_seed": sweep.root_seed,
             "realizations": sweep.realizations, "n_samples": sweep.n_samples}  # fmt: skip
    return xr.Dataset(data, coords=coords, attrs=attrs)


def sweep_frame(sweep):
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
