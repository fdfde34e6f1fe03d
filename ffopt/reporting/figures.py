"""Figure builders: data in, matplotlib Figure out (no pyplot state, no display).

Every figure is readable in print: labelled axes with units, a legend per run or sweep, the
true parameter dashed.  Runs overlay on the same axes (the paper's Figs. 4 and 5 overlay online
noise-free, online noisy and batch noisy).
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from ffopt.feedforward.basis import PARAMETER_UNITS
from ffopt.reporting.data import RunData, SweepData
from ffopt.schema import THEORY_SHARE_LIMIT

WIDTH = 7.0  # inches: a journal column and a half


#: Signals longer than this are drawn as their min/max envelope over ENVELOPE_BUCKETS buckets:
#: a figure is ~1000 pixels wide, and a million-point line costs seconds per figure (the
#: legend's placement alone searches every point) without showing more.
MAX_POINTS = 20_000
ENVELOPE_BUCKETS = 4_000


def _buckets(n: int) -> tuple[int, int]:
    """Samples per bucket and how many samples the buckets cover (the rest is drawn as it
    is), for a signal of ``n > MAX_POINTS`` samples."""
    size = n // ENVELOPE_BUCKETS
    return size, ENVELOPE_BUCKETS * size


def envelope(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(t, y)`` as drawn: unchanged up to :data:`MAX_POINTS` samples, else, per bucket of
    consecutive samples, the samples where y is smallest and largest, in time order (every
    point drawn is a sample of the signal; the extremes are kept).  A bucket with no finite
    value is drawn as a gap."""
    n = y.size
    if n <= MAX_POINTS:
        return t, y
    size, whole = _buckets(n)
    blocks = y[:whole].reshape(ENVELOPE_BUCKETS, size)
    finite = np.isfinite(blocks)
    low = np.argmin(np.where(finite, blocks, np.inf), axis=1)
    high = np.argmax(np.where(finite, blocks, -np.inf), axis=1)
    first, second = np.minimum(low, high), np.maximum(low, high)
    offsets = np.arange(ENVELOPE_BUCKETS) * size
    index = np.stack([offsets + first, offsets + second], axis=1).ravel()
    index = np.concatenate([index, np.arange(whole, n)])  # the tail as it is
    values = y[index].astype(float)
    empty = np.repeat(~finite.any(axis=1), 2)
    values[: empty.size][empty] = np.nan
    return t[index], values


def upper_envelope(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(t, y)`` up to :data:`MAX_POINTS` samples, else each bucket's largest value, drawn
    from its first to its last sample (a step): the level a log axis should show, without the
    downward spikes of each bucket's smallest |e| (zero crossings)."""
    n = y.size
    if n <= MAX_POINTS:
        return t, y
    size, whole = _buckets(n)
    blocks = y[:whole].reshape(ENVELOPE_BUCKETS, size)
    with np.errstate(invalid="ignore"):
        top = np.nanmax(np.where(np.isfinite(blocks), blocks, np.nan), axis=1)
    edges = np.stack([t[:whole:size], t[size - 1 : whole : size]], axis=1).ravel()
    return np.concatenate([edges, t[whole:]]), np.concatenate([np.repeat(top, 2), y[whole:]])


def _band(t: np.ndarray, lower: np.ndarray, upper: np.ndarray):
    """A shaded band as drawn: per bucket the lowest lower and the highest upper bound (the
    band drawn contains the band of every sample)."""
    if t.size <= MAX_POINTS:
        return t, lower, upper
    size, whole = _buckets(t.size)
    lo = np.nanmin(lower[:whole].reshape(ENVELOPE_BUCKETS, size), axis=1)
    hi = np.nanmax(upper[:whole].reshape(ENVELOPE_BUCKETS, size), axis=1)
    starts = t[:whole:size]
    # each bucket's bounds hold from its first to its last sample: a step band
    edges = np.stack([starts, t[size - 1 : whole : size]], axis=1).ravel()
    return (np.concatenate([edges, t[whole:]]),
            np.concatenate([np.repeat(lo, 2), lower[whole:]]),
            np.concatenate([np.repeat(hi, 2), upper[whole:]]))  # fmt: skip


def _parameter_name(names, p: int) -> str:
    return names[p] if p < len(names) else f"psi{p + 1}"


#: One colour per estimation method in every figure and report (the first word of its
#: label: LS, IV, OE, RLS-free names map by that word); batch and online differ by line style.
METHOD_COLOURS = {"LS": "#1f77b4", "IV": "#d62728", "OE": "#2ca02c", "none": "#7f7f7f"}
PROCEDURE_STYLES = {"batch": "-", "online": "--"}


def method_colours(views) -> list[str | None]:
    """Each result's colour: its method's (:data:`METHOD_COLOURS`) where the results' methods
    and procedures tell them all apart, else None (matplotlib's cycle: several runs of one
    method, e.g. with and without noise, need colours of their own)."""
    keys = [(_method_word(v), getattr(v.result, "procedure", "")) for v in views]
    if len(set(keys)) != len(keys) or any(k[0] not in METHOD_COLOURS for k in keys):
        return [None] * len(views)
    return [METHOD_COLOURS[k[0]] for k in keys]


def _method_word(view) -> str:
    if not getattr(view.result, "estimates", True):
        return "none"
    words = str(view.method).split()
    return words[0] if words else ""  # a file's method label may be empty (another writer)


def _procedure_style(view) -> str:
    return PROCEDURE_STYLES.get(str(getattr(view.result, "procedure", "")), "-")


def _marker_face(view, colour) -> str | None:
    """Markers of online results hollow where colours follow the method (batch filled), so
    batch and online of one method stay apart in point plots too."""
    online = str(getattr(view.result, "procedure", "")) == "online"
    return "none" if colour is not None and online else None


def _theta_label(names: list[str], p: int) -> str:
    name = _parameter_name(names, p)
    unit = PARAMETER_UNITS.get(name)
    return f"θ ({name})" + (f" [{unit}]" if unit else "")


def _convergence_window(runs: list[RunData]) -> tuple[float, float] | None:
    """From the first change of an online estimate to 0.15 s later (the paper: 0.04-0.2 s)."""
    starts = []
    for run in runs:
        moved = np.nonzero(np.any(run.theta != run.theta[0], axis=1))[0]
        if run.recursive and moved.size:
            starts.append(run.t[moved[0]])
    if not starts:
        return None
    t0 = min(starts)
    return max(0.0, t0 - 0.01), t0 + 0.15


def parameter_figure(runs: list[RunData]) -> Figure:
    """theta against time (Fig. 4): online theta(t), batch the per-task steps, theta0 dashed,
    the 99.7 % band from the RLS covariance where there is noise, and a zoom on convergence."""
    n_a = runs[0].theta.shape[1]
    window = _convergence_window(runs)
    fig = Figure(figsize=(WIDTH * (1.35 if window else 1.0), 3.4 * n_a), layout="constrained")
    # the zoom on convergence is a panel of its own beside each parameter's axis (as an inset
    # it covered half of the traces it is about)
    grid = fig.subplots(n_a, 2 if window else 1, squeeze=False,
                        width_ratios=[2.3, 1] if window else None)  # fmt: skip
    axes = grid[:, 0]
    for p, ax in enumerate(axes):
        targets = [ax]
        if window is not None:
            zoom = grid[p, 1]
            zoom.set_xlim(*window)
            zoom.set_title("convergence (zoom)", fontsize=9)
            zoom.set_xlabel("time [s]")
            zoom.tick_params(labelsize=8)
            zoom.grid(alpha=0.3)
            targets.append(zoom)
        colours = method_colours(runs)
        for target in targets:
            for run, colour in zip(runs, colours, strict=True):
                if target is ax:
                    t, theta = envelope(run.t, run.theta[:, p])
                else:  # the zoom draws every sample of its window
                    inside = np.flatnonzero((run.t >= window[0]) & (run.t <= window[1]))
                    near = slice(max(inside[0] - 1, 0), inside[-1] + 2) if inside.size else \
                        slice(0, 0)  # fmt: skip
                    t, theta = run.t[near], run.theta[near, p]
                (line,) = target.plot(t, theta, label=run.name, lw=1.2, color=colour,
                                      ls=_procedure_style(run) if colour else "-")  # fmt: skip
                if run.interval is not None and run.noise_variance > 0 and target is ax:
                    tb, lo, hi = _band(run.t, run.interval[:, p, 0], run.interval[:, p, 1])
                    target.fill_between(tb, lo, hi, color=line.get_color(), alpha=0.2, lw=0,
                                        label=f"{run.name}: 99.7 % (RLS covariance)")  # fmt: skip
            truth = runs[0].theta_true
            steps = runs[0].theta_true_tasks
            if steps is not None:  # the plant changes: theta0 of the plant in force
                at, after = runs[0].changes
                edges = np.concatenate([[runs[0].t[0]], at, [runs[0].t[-1]]])
                values = np.concatenate([[truth[p]], after[:, p]])
                target.stairs(values, edges, color="k", ls="--", lw=1.0, baseline=None,
                              label="θ0 (true)" if target is ax else None)  # fmt: skip
            elif truth is not None:
                target.axhline(truth[p], color="k", ls="--", lw=1.0,
                               label="θ0 (true)" if target is ax else None)  # fmt: skip
            elif runs[0].theta_noise_free is not None:  # no theta0: the noise-free estimate
                target.axhline(runs[0].theta_noise_free[-1, p], color="k", ls=":", lw=1.0,
                               label="noise-free estimate (last task)" if target is ax
                               else None)  # fmt: skip
        if window is not None:
            values = np.concatenate(
                [r.theta[(r.t >= window[0]) & (r.t <= window[1]), p] for r in runs]
            )
            values = values[np.isfinite(values)]
            if values.size:  # robust: a swing of a few samples (recursive IV) stays outside
                lo, hi = (float(v) for v in np.percentile(values, [5, 100]))
                if runs[0].theta_true is not None:
                    lo = min(lo, float(runs[0].theta_true[p]))
                    hi = max(hi, float(runs[0].theta_true[p]))
                pad = 0.05 * ((hi - lo) or max(abs(hi), 1.0))
                targets[1].set_ylim(lo - pad, hi + pad)
        _robust_limits(ax, runs, p)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(_theta_label(runs[0].basis_names, p))
        ax.set_title("Feedforward parameter estimate")
        ax.grid(alpha=0.3)
    _legend_below(axes[0], ncol=3)  # one legend under the figure (constrained layout makes room)
    return fig


#: A start-up transient is left outside the y-range when it spans more than this many times
#: the range of the estimates after it (recursive IV's first 20 ms: 11 kg to -3.3 kg around 2).
TRANSIENT_RATIO = 4.0


def _robust_limits(ax, runs: list[RunData], p: int) -> None:
    """The y-range of parameter ``p`` from the estimates and their references (the covariance
    band starts at sqrt(p0) and would dominate).  Where the first task's start-up swings far
    beyond everything after it (:data:`TRANSIENT_RATIO`), the range is that of the rest and
    the swing is marked with its extremes, so that a 7 % bias stays visible."""
    refs = []
    if runs[0].theta_true is not None:
        refs.append(np.atleast_1d(runs[0].theta_true[p]))
    if runs[0].theta_true_tasks is not None:
        refs.append(runs[0].theta_true_tasks[:, p])
    whole = np.concatenate([r.theta[:, p] for r in runs] + refs)
    whole = whole[np.isfinite(whole)]
    if not whole.size:
        return
    later = np.concatenate([r.theta[r.t >= _first_task_end(r), p] for r in runs] + refs)
    later = later[np.isfinite(later)]
    lo, hi = float(whole.min()), float(whole.max())
    if later.size:
        late_lo, late_hi = float(later.min()), float(later.max())
        span = (late_hi - late_lo) or max(abs(late_hi), 1e-300)
        if hi - lo > TRANSIENT_RATIO * span:
            lo, hi = late_lo, late_hi
            ax.annotate(f"start-up outside the range: {whole.min():.3g} .. {whole.max():.3g}",
                        xy=(0.99, 0.03), xycoords="axes fraction", va="bottom", ha="right",
                        fontsize=7, color="0.3",
                        bbox={"facecolor": "white", "alpha": 0.8, "lw": 0})  # fmt: skip
    pad = 0.08 * ((hi - lo) or max(abs(hi), 1.0))
    ax.set_ylim(lo - pad, hi + pad)


def _first_task_end(run: RunData) -> float:
    starts = run.task_start_times
    return float(starts[1]) if starts.size > 1 else float(run.t[run.t.size // 10])


def error_figure(runs: list[RunData]) -> Figure:
    """Positioning error r_s - y0 against time with a scaled reference (Fig. 5), and below it
    |e| on a log scale (the envelope of every bucket's largest), where errors of 1e-2, 3e-4
    and 5e-8 m are all visible: batch task 1, online LS and IV."""
    fig = Figure(figsize=(WIDTH, 5.6), layout="constrained")
    ax, log_ax = fig.subplots(2, 1, sharex=True)
    peak = max(float(np.nanmax(np.abs(run.error))) for run in runs) or 1.0
    ref = runs[0]
    scale = peak / (float(np.nanmax(np.abs(ref.r))) or 1.0)
    ax.plot(*envelope(ref.t, ref.r * scale), color="0.6", lw=1.0,
            label=f"reference × {scale:.2g}")  # fmt: skip
    colours = method_colours(runs)
    for run, colour in zip(runs, colours, strict=True):
        ax.plot(*envelope(run.t, run.error), lw=1.0, label=run.name, color=colour,
                ls=_procedure_style(run) if colour else "-")  # fmt: skip
    ax.set_ylabel("positioning error [m]")
    ax.set_title("Positioning error e = r_s − y0")
    _legend_below(ax, ncol=4)
    ax.grid(alpha=0.3)
    for run, colour in zip(runs, colours, strict=True):
        t, magnitude = upper_envelope(run.t, np.abs(run.error))
        magnitude = np.where(magnitude > 0, magnitude, np.nan)  # exact zeros have no log
        log_ax.plot(t, magnitude, lw=1.0, label=run.name, color=colour,
                    ls=_procedure_style(run) if colour else "-")  # fmt: skip
    if any(line.get_ydata().size and np.any(np.isfinite(line.get_ydata()))
           for line in log_ax.lines):  # fmt: skip
        log_ax.set_yscale("log")
    log_ax.set_xlabel("time [s]")
    log_ax.set_ylabel("|e| [m] (envelope)")
    log_ax.grid(alpha=0.3, which="both")
    return fig


def control_figure(runs: list[RunData]) -> Figure:
    """Control signals u, u_ff and u_fb against time."""
    fig = Figure(figsize=(WIDTH, 6.0), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    for ax, (field, label) in zip(axes, [("u", "u"), ("u_ff", "u_ff"), ("u_fb", "u_fb")],
                                  strict=True):  # fmt: skip
        for run in runs:
            ax.plot(*envelope(run.t, getattr(run, field)), lw=1.0, label=run.name)
        ax.set_ylabel(f"{label} [N]")
        ax.grid(alpha=0.3)
    axes[0].set_title("Control signals: total, feedforward, feedback")
    _legend_below(axes[0], ncol=4)
    axes[-1].set_xlabel("time [s]")
    return fig


def _task_label(task: int) -> str:
    return f"after task {task + 1}"


def _sweep_axes(sweeps: list[SweepData], height: float = 3.6, panels: int = 1):
    """A figure over the swept value, one axes per panel (a parameter each, stacked, the
    swept axis shared): log-scaled where the values were log-spaced (noise levels), words as
    categories.  Returns the figure and its axes (one axes, or a list of them)."""
    fig = Figure(figsize=(WIDTH, height * (1 if panels == 1 else 0.75 * panels)),
                 layout="constrained")  # fmt: skip
    axes = fig.subplots(panels, 1, sharex=True, squeeze=False)[:, 0]
    for ax in axes:
        _swept_axis(ax, sweeps[0])
    for ax in axes[:-1]:
        ax.set_xlabel("")
    return fig, (axes[0] if panels == 1 else list(axes))


def _parameters(sweeps: list[SweepData], p: int | None) -> list[int]:
    """The parameters a figure draws: ``p``, or every one of the basis (a panel each)."""
    return [p] if p is not None else list(range(sweeps[0].mean.shape[2]))


def _swept_axis(ax, sw: SweepData) -> None:
    logarithmic = sw.numeric and sw.log_values and np.all(sw.x > 0)
    if logarithmic:
        ax.set_xscale("log")
    if sw.numeric and np.unique(sw.x).size == 1:  # one level: a decade (or 10 %) around it
        x = float(sw.x[0])
        half = 0.1 * abs(x) or 1.0
        ax.set_xlim(*((x / 10, x * 10) if logarithmic else (x - half, x + half)))
    if not sw.numeric:
        ax.set_xticks(sw.x, sw.labels)
    ax.set_xlabel(sw.x_label)


#: Where several results share a swept value, their markers are set this far apart (a
#: fraction of a decade on log axes, of the axis' span otherwise), so that equal means of
#: batch and online do not hide one another.  Lines through them (theory curves) stay exact.
DODGE = 0.03


def dodged(sw: SweepData, index: int, count: int) -> np.ndarray:
    """The x of result ``index`` of ``count`` drawn over one swept axis: its values, moved
    sideways by :data:`DODGE` steps about the centre (unchanged for a single result)."""
    x = np.asarray(sw.x, float)
    if count < 2:
        return x
    step = index - (count - 1) / 2
    if sw.numeric and sw.log_values and np.all(x > 0):
        return x * 10.0 ** (DODGE * step)
    if not sw.numeric:  # categories at 0, 1, 2, ...
        return x + 2 * DODGE * step
    span = float(np.ptp(x)) or (0.1 * abs(float(x[0])) or 1.0)
    return x + DODGE * span * step


def _finish(ax, ylabel: str, title: str) -> None:
    """Label, title and grid; for the titled (first) panel, the legend below the figure,
    outside the data."""
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    if title:
        _legend_below(ax)
    ax.grid(alpha=0.3, which="both")


def _legend_below(ax, ncol: int = 2) -> None:
    """``ax``'s legend under the figure (constrained layout makes room), never over data."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.figure.legend(handles, labels, loc="outside lower center", ncol=ncol, fontsize=8)


def _reference_line(ax, sw: SweepData, task: int, p: int) -> None:
    """The bias reference: a level line where it is the same at every point (a noise sweep),
    else a dashed curve over the points (theta0 moves with the swept value)."""
    ref = sw.reference[:, task, p]
    if np.all(ref == ref[0]):
        ax.axhline(ref[0], color="k", ls="--", lw=1.0, label=sw.reference_label)
    else:
        ax.plot(sw.x, ref, "k--", lw=1.0, label=sw.reference_label)


def _theory_valid(sw: SweepData, task: int, mean: bool = False) -> np.ndarray:
    """(points,) where the theory's spread (or, with ``mean``, its mean) applies by the
    theory's own measure, as the sweep stored it (``/sweep/theory_std_applies``,
    ``theory_mean_applies``: the noise's share of the matrix it linearises around at most
    :data:`THEORY_SHARE_LIMIT`, where the quantity is an expansion in the noise).  Elsewhere
    the figures draw no theory: a prediction the theory itself disowns is not shown.  Files
    from before the flags: the spread by the stored share, the mean everywhere."""
    flag = getattr(sw.result, "theory_mean_applies" if mean else "theory_std_applies", None)
    if flag is not None:
        return np.asarray(flag)[:, task] != 0
    share = getattr(sw.result, "theory_noise_share", None)
    if share is None or mean:
        return np.ones(sw.x.size, dtype=bool)
    return ~(np.asarray(share)[:, task] > THEORY_SHARE_LIMIT)


def _theory_lines(ax, sw: SweepData, task: int, p: int, relative: bool, color=None,
                  x=None) -> None:  # fmt: skip
    """The theory as a dense curve (noise sweeps, when it could be rebuilt) and at the
    points (``x``: where its Monte Carlo markers were drawn, :func:`dodged`)."""
    scale = sw.reference[:, task, p] if relative else 1.0
    offset = 1.0 if relative else 0.0
    valid = _theory_valid(sw, task, mean=True)  # where the theory says it applies
    if sw.theory_curve is not None and valid.all():
        grid, values = sw.theory_curve
        curve_scale = sw.reference[0, task, p] if relative else 1.0
        ax.plot(grid, values[:, task, p] / curve_scale - offset, "-", color=color,
                label=f"{sw.name}: theory (first order)")  # fmt: skip
    theory = np.where(valid, sw.theory[:, task, p], np.nan)
    if np.any(np.isfinite(theory)):
        ax.plot(
            sw.x if x is None else x,
            theory / scale - offset,
            "x",
            color=color or "k",
            label=f"{sw.name}: theory at the {'levels' if sw.noise_sweep else 'values'}",
        )


def _against(sw: SweepData) -> str:
    return "noise" if sw.noise_sweep else sw.parameter


def sweep_mean_figure(sweeps: list[SweepData], task: int = -1, p: int | None = None) -> Figure:
    """Mean estimate with the 99.7 % interval of the mean against the swept value, theory;
    a panel per parameter (``p`` for one)."""
    params = _parameters(sweeps, p)
    fig, axes = _sweep_axes(sweeps, panels=len(params))
    for ax, q in zip(np.atleast_1d(axes), params, strict=True):
        for i, (sw, colour) in enumerate(zip(sweeps, method_colours(sweeps), strict=True)):
            mean = sw.mean[:, task, q]
            lo, hi = sw.mean_interval[:, task, q, 0], sw.mean_interval[:, task, q, 1]
            label = f"{sw.name}: Monte Carlo mean, 99.7 %"
            face = _marker_face(sw, colour)
            x = dodged(sw, i, len(sweeps))
            # yerr as one (2, N) array: a list of arrays made matplotlib 3.8 convert a
            # 1-element array to a scalar (numpy's DeprecationWarning) for a one-level sweep
            bars = ax.errorbar(x, mean, yerr=np.array([mean - lo, hi - mean]), fmt="o",
                               capsize=3, color=colour, mfc=face, label=label)  # fmt: skip
            _theory_lines(ax, sw, task, q, relative=False, color=bars.lines[0].get_color(),
                          x=x)  # fmt: skip
        _reference_line(ax, sweeps[0], task, q)
        title = (f"Estimate {_task_label(task % sweeps[0].mean.shape[1])} against "
                 f"{_against(sweeps[0])}")  # fmt: skip
        _finish(ax, _theta_label(sweeps[0].basis_names, q), title if q == params[0] else "")
    return fig


def sweep_bias_figure(sweeps: list[SweepData], task: int = -1, p: int | None = None) -> Figure:
    """Relative bias (mean / reference - 1) against the swept value, Monte Carlo and theory;
    a panel per parameter."""
    params = _parameters(sweeps, p)
    fig, axes = _sweep_axes(sweeps, panels=len(params))
    symbol = "θ0" if sweeps[0].reference_label.startswith("θ0") else "θ(noise-free)"
    for ax, q in zip(np.atleast_1d(axes), params, strict=True):
        for i, (sw, colour) in enumerate(zip(sweeps, method_colours(sweeps), strict=True)):
            truth = sw.reference[:, task, q]
            face = _marker_face(sw, colour)
            x = dodged(sw, i, len(sweeps))
            (points,) = ax.plot(x, sw.mean[:, task, q] / truth - 1, "o", color=colour,
                                mfc=face, label=f"{sw.name}: Monte Carlo")  # fmt: skip
            _theory_lines(ax, sw, task, q, relative=True, color=points.get_color(), x=x)
        ax.axhline(0.0, color="k", ls="--", lw=1.0)
        name = _parameter_name(sweeps[0].basis_names, q)
        _finish(ax, f"{name}: θ/{symbol} − 1 [-]",
                "Relative bias of the estimate" if q == params[0] else "")  # fmt: skip
    return fig


def sweep_spread_figure(sweeps: list[SweepData], task: int = -1, p: int | None = None) -> Figure:
    """Every estimate per point (dots) and the central 99.7 % of them (band); a panel per
    parameter."""
    params = _parameters(sweeps, p)
    fig, axes = _sweep_axes(sweeps, panels=len(params))
    for ax, q in zip(np.atleast_1d(axes), params, strict=True):
        for i, (sw, colour) in enumerate(zip(sweeps, method_colours(sweeps), strict=True)):
            values = sw.theta[:, :, task, q]
            xs = np.repeat(dodged(sw, i, len(sweeps))[:, None], values.shape[1], axis=1)
            points = ax.scatter(xs.ravel(), values.ravel(), s=4, alpha=0.25, color=colour,
                                label=f"{sw.name}: estimates")  # fmt: skip
            ax.fill_between(sw.x, sw.interval[:, task, q, 0], sw.interval[:, task, q, 1],
                            color=points.get_facecolor()[0], alpha=0.15,
                            label=f"{sw.name}: central 99.7 %")  # fmt: skip
        _reference_line(ax, sweeps[0], task, q)
        title = f"Spread of the estimates against {_against(sweeps[0])}"
        _finish(ax, _theta_label(sweeps[0].basis_names, q), title if q == params[0] else "")
    return fig


def sweep_std_figure(sweeps: list[SweepData], task: int = -1, p: int | None = None) -> Figure:
    """Monte Carlo standard deviation of the estimate against the swept value (theory where
    it applies); a panel per parameter."""
    params = _parameters(sweeps, p)
    fig, axes = _sweep_axes(sweeps, panels=len(params))
    for ax, q in zip(np.atleast_1d(axes), params, strict=True):
        for i, (sw, colour) in enumerate(zip(sweeps, method_colours(sweeps), strict=True)):
            x = dodged(sw, i, len(sweeps))
            (line,) = ax.plot(x, sw.std[:, task, q], marker="o", color=colour,
                              mfc=_marker_face(sw, colour), ls=_procedure_style(sw),
                              label=f"{sw.name}: Monte Carlo")  # fmt: skip
            theory_std = np.where(_theory_valid(sw, task), sw.theory_std[:, task, q], np.nan)
            if np.any(np.isfinite(theory_std)):
                ax.plot(x, theory_std, "x:", color=line.get_color(),
                        label=f"{sw.name}: theory")  # fmt: skip
        if np.all(np.concatenate([sw.std[:, task, q] for sw in sweeps]) > 0):
            ax.set_yscale("log")
        title = f"Standard deviation {_task_label(task % sweeps[0].mean.shape[1])}"
        _finish(ax, f"sd of {_theta_label(sweeps[0].basis_names, q)}",
                title if q == params[0] else "")  # fmt: skip
    return fig


def sweep_rms_figure(sweeps: list[SweepData], task: int = -1) -> Figure:
    """Mean RMS positioning error of a task against the swept value."""
    fig, ax = _sweep_axes(sweeps)
    for i, (sw, colour) in enumerate(zip(sweeps, method_colours(sweeps), strict=True)):
        ax.plot(dodged(sw, i, len(sweeps)), sw.rms_error_mean[:, task], marker="o", color=colour,
                mfc=_marker_face(sw, colour), ls=_procedure_style(sw), label=sw.name)  # fmt: skip
    if np.all(np.concatenate([sw.rms_error_mean[:, task] for sw in sweeps]) > 0):
        ax.set_yscale("log")
    title = f"RMS error in task {task % sweeps[0].rms_error_mean.shape[1] + 1}"
    _finish(ax, "RMS positioning error [m]", title)
    return fig


def method_comparison_figure(group: list[SweepData], task: int = -1, p: int = 0) -> Figure:
    """LS, IV and OE on one experiment: |relative bias|, spread, efficiency (Monte Carlo sd over
    the Cramer-Rao bound, 1 for an efficient estimator) and RMS positioning error against the
    noise variance, one line per method (Monte Carlo; theory dashed)."""
    bounded = any(_efficiency(sw) is not None for sw in group)
    if bounded:  # four panels: two rows, the swept axis labelled on the lower one
        fig = Figure(figsize=(WIDTH, 6.2), layout="constrained")
        grid = fig.subplots(2, 2, sharex=True)
        axes = [grid[0, 0], grid[0, 1], grid[1, 0], grid[1, 1]]
    else:
        fig = Figure(figsize=(WIDTH, 3.4), layout="constrained")
        axes = list(fig.subplots(1, 3))
    for i, ax in enumerate(axes):
        _swept_axis(ax, group[0])
        if bounded and i < 2:
            ax.set_xlabel("")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
    rms_axis = axes[-1]
    for sw, colour in zip(group, method_colours(group), strict=True):
        x = sw.x
        bias = np.abs(sw.mean[:, task, p] / sw.reference[:, task, p] - 1)
        (line,) = axes[0].plot(x, bias, "o-", label=sw.method, color=colour)
        axes[1].plot(x, sw.std[:, task, p], "o-", color=line.get_color(), label=sw.method)
        theory_std = np.where(_theory_valid(sw, task), sw.theory_std[:, task, p], np.nan)
        if np.any(np.isfinite(theory_std)):
            axes[1].plot(x, theory_std, "--", color=line.get_color(),
                         label=f"{sw.method}: theory")  # fmt: skip
        efficiency = _efficiency(sw)
        if bounded and efficiency is not None:
            axes[2].plot(x, efficiency[:, task, p], "o-", color=line.get_color(),
                         label=sw.method)  # fmt: skip
        rms_axis.plot(x, sw.rms_error_mean[:, task], "o-", color=line.get_color(),
                      label=sw.method)  # fmt: skip
    axes[0].set_title("|relative bias|", fontsize=10)
    axes[1].set_title("standard deviation", fontsize=10)
    if bounded:
        axes[2].axhline(1.0, color="0.4", lw=0.8, ls=":")
        axes[2].set_title("sd / Cramér-Rao bound", fontsize=10)
    rms_axis.set_title(f"RMS error, task {task % group[0].rms_error_mean.shape[1] + 1} [m]",
                       fontsize=10)  # fmt: skip
    if group[0].mean.shape[2] > 1:  # which parameter, where the basis has several
        fig.suptitle(_theta_label(group[0].basis_names, p), fontsize=10)
    if bounded:  # one legend for the methods (colours), the theory's in its own panel
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncol=len(group), fontsize=8)
        if any(line.get_linestyle() == "--" for line in axes[1].lines):
            from matplotlib.lines import Line2D

            axes[1].legend([Line2D([], [], color="0.3", ls="--")], ["first-order theory"],
                           fontsize=7)  # fmt: skip
    else:
        for ax in axes:
            ax.legend(fontsize=7)
    return fig


def _efficiency(sw: SweepData) -> np.ndarray | None:
    """The sweep's stored ``/sweep/efficiency`` where it has finite values, else None."""
    value = getattr(sw.result, "efficiency", None)
    if value is None or not np.any(np.isfinite(value)):
        return None
    return value
