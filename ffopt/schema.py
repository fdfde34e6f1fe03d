"""The result schema: every dataset of a run file and a sweep file, declared once.

Each :class:`Dataset` names one HDF5 dataset (``group/name``), its labelled dimensions, its
unit, what it means (with the paper's equation), and, for the per-sample estimator traces,
that an estimator records it (``Estimator.records``).  The compiled kernel's trace arrays
(:class:`ffopt.kernel.layout.Traces`), the store's file layouts (:mod:`ffopt.store`), the
API's :class:`ffopt.Run` / :class:`ffopt.Sweep`, their labelled forms (``to_xarray``,
``to_dataframe``) and the report all iterate over these tuples; a new dataset is one line here
(and the code that computes it).

Array convention (as everywhere in ffopt): signals are indexed by sample ``k = 0 .. N-1`` with
``t = k Ts``; per-parameter arrays have the parameter last; sweep arrays are ``(L points, R
realizations, n_tasks, n_a)``; tasks are numbered from 1 in tables and coordinates, indexed
from 0 in arrays.  Dimensions: ``time`` (N), ``parameter`` (n_a, the basis names), ``task``,
``level`` (the swept points), ``realization``, ``bound`` (lower, upper), ``curve`` (the dense
variance grid of the theory curve), ``change`` (plant changes), ``coefficient``.  Where a
dataset's leading dimension is constant it may be stored without it (``dims`` then name the
trailing dimensions of what is stored: a noise sweep's ``theta_true`` is ``(parameter,)``, a
parameter sweep's ``(level, parameter)``).

Units: SI as in the paper (m, N, s); ``theta`` means the unit of each parameter
(:data:`ffopt.feedforward.basis.PARAMETER_UNITS`: acceleration kg, ...), ``1`` a ratio,
``""`` none.  Pure Python: no numpy, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

#: Two-sided coverage of the stored intervals (``theta_mean_interval``, ``theta_interval``).
COVERAGE = 0.997
Z_997 = 2.967737925  # standard normal quantile of 0.9985 (scipy.stats.norm.ppf(0.9985))


@dataclass(frozen=True)
class Dataset:
    """One stored array: ``group/name`` in the file."""

    group: str  # "signals", "tasks", "model", "model/changes", "sweep"
    name: str
    dims: tuple[str, ...]
    unit: str
    meaning: str
    #: stored in every file of its kind (else only where it applies, None when absent)
    required: bool = True
    #: a per-sample trace of the estimator (kernel ``Traces``), stored where it records it
    trace: bool = False

    @property
    def path(self) -> str:
        return f"{self.group}/{self.name}"

    @property
    def kind(self) -> str:
        """What its values are: ``"integer"``, ``"text"`` (or numbers: ``"text or number"``)
        or ``"real"`` (:data:`INTEGER`, :data:`TEXT`)."""
        if self.path in INTEGER:
            return "integer"
        return TEXT.get(self.path, "real")


#: Datasets of whole numbers (indices, counts, flags); every other number is real.
INTEGER = frozenset({"signals/task", "tasks/start", "tasks/flags", "model/changes/start",
                     "model/changes/task", "sweep/failed_at", "sweep/count",
                     "sweep/theory_mean_applies", "sweep/theory_std_applies"})  # fmt: skip
#: Datasets that hold text (the swept key; a parameter sweep's values may be words).
TEXT = {"sweep/parameter": "text", "sweep/values": "text or number"}


def _signals(*rows) -> tuple[Dataset, ...]:
    return tuple(Dataset("signals", *row) for row in rows)


#: ``/signals``: every sample of a run.
SIGNALS: tuple[Dataset, ...] = _signals(
    ("t", ("time",), "s", "time t = k Ts"),
    ("r", ("time",), "m", "reference r (fourth-order point-to-point moves)"),
    ("r_shaped", ("time",), "m", "shaped reference r_s = C_r r (eq. 39)"),
    ("u", ("time",), "N", "plant input u = u_ff + u_fb"),
    ("u_ff", ("time",), "N", "feedforward u_ff = theta^T Psi(q) r (Definition 2)"),
    ("u_fb", ("time",), "N", "feedback u_fb = C_fb(q) (r_s - y_m)"),
    ("y0", ("time",), "m", "noise-free output y0 = P u"),
    ("y_m", ("time",), "m", "measured output y_m = y0 + v (eq. 25)"),
    ("v", ("time",), "m", "measurement noise v, white and Gaussian"),
    ("error", ("time",), "m", "positioning error r_s - y0 (eq. 3)"),
    ("theta", ("time", "parameter"), "theta", "the parameter in use at each sample"),
    ("task", ("time",), "", "the 0-based task of each sample"),
    ("phi", ("time", "parameter"), "", "regressor phi = Psi(q) y_m (eq. 27)", False, True),
    ("ubar", ("time",), "N", "ubar = B(q) u, past inputs only (eq. 13)", False, True),
    ("covariance_diagonal", ("time", "parameter"), "", "diag P of a recursive estimator "
     "(RLS: the inverse information, without the noise scale)", False, True),
    ("instrument", ("time", "parameter"), "", "the instrument z in use (IV estimators, "
     "docs/theory.md §4)", False, True),
)  # fmt: skip

#: The estimator traces (kernel ``Traces`` besides ``theta``), in the kernel's order.
TRACES: tuple[Dataset, ...] = tuple(d for d in SIGNALS if d.trace)

#: ``/tasks``: one row per task of a run.
TASKS: tuple[Dataset, ...] = tuple(Dataset("tasks", *row) for row in (
    ("start", ("task",), "", "first sample of each task"),
    ("theta", ("task", "parameter"), "theta", "online: theta at the task's last sample; batch: "
     "the estimate from the task's data (used in the next task)"),
    ("rms_error", ("task",), "m", "RMS of the positioning error over the task"),
    ("max_error", ("task",), "m", "largest |positioning error| over the task"),
    ("flags", ("task",), "", "bit 1: batch update singular (previous estimate kept); bit 2: "
     "online initial window still open; bit 3: output-error iterations did not converge (the best "
     "point found kept)"),
    ("theta_noise_free", ("task", "parameter"), "theta", "the same experiment's estimates "
     "without noise (the bias reference where no theta0 exists)", False),
    ("theta_true", ("task", "parameter"), "theta", "theta0 of the plant in force at each "
     "task's end (plants that change during the run)", False),
    ("crb_std", ("task", "parameter"), "theta", "Cramer-Rao bound of the task's estimate as "
     "a standard deviation, with the run's estimates in use (docs/theory.md §8)", False),
    ("condition", ("task",), "", "2-norm condition number of the task's normal (LS) or IV "
     "matrix as the kernel solves it: the estimate keeps about 16 - log10 of it digits", False),
))  # fmt: skip

#: The theory's ``noise_share`` above this: the noise is no longer small against the normal
#: (IV) matrix the first-order theory linearises around (a note in the sweep; docs/theory.md §4).
THEORY_SHARE_LIMIT = 0.1

#: A task's ``condition`` above this: its estimate keeps fewer than about 6 significant digits
#: (a note in the CLI and the report; ffopt.simulation.conditioning).
DIGITS_LIMIT = 1e10

#: ``/model``: the loop actually simulated (q^-1 coefficients: ``c[i]`` multiplies x(k - i)).
MODEL: tuple[Dataset, ...] = tuple(Dataset("model", *row) for row in (
    ("plant_num", ("coefficient",), "", "discrete plant numerator B (ZOH)"),
    ("plant_den", ("coefficient",), "", "discrete plant denominator A"),
    ("feedback_num", ("coefficient",), "", "feedback controller numerator"),
    ("feedback_den", ("coefficient",), "", "feedback controller denominator"),
    ("shaper", ("coefficient",), "", "input shaper C_r = B (eq. 39)"),
    ("basis", ("parameter", "coefficient"), "", "basis functions psi_i(q) (eq. 6, 29)"),
    ("theta_true", ("parameter",), "theta", "theta0 (Corollary 1), where the basis spans the "
     "plant", False),
    ("theta_projection", ("parameter",), "theta", "least-squares fit of the plant denominator "
     "by the basis", False),
    ("crossovers_hz", ("crossover",), "Hz", "every gain crossover |L| = 1 (closed loop)", False),
    ("phase_margins_deg", ("crossover",), "deg", "the phase margin at each crossover", False),
    ("phase_crossovers_hz", ("phase_crossover",), "Hz", "every phase crossover of -180 deg",
     False),
    ("gain_margins_db", ("phase_crossover",), "dB", "the gain margin 20 log10(1/|L|) at each "
     "phase crossover (below 0 dB where lowering the gain destabilises)", False),
))  # fmt: skip

#: ``/model/changes``: the plants after each change (plants that change during the run).
CHANGES: tuple[Dataset, ...] = tuple(Dataset("model/changes", *row, False) for row in (
    ("start", ("change",), "", "first sample with the new plant"),
    ("task", ("change",), "", "0-based task of that sample"),
    ("plant_num", ("change", "coefficient"), "", "the new plant's numerator (zero-padded)"),
    ("plant_den", ("change", "coefficient"), "", "the new plant's denominator (zero-padded)"),
    ("theta_true", ("change", "parameter"), "theta", "theta0 of the new plant (NaN where the "
     "basis does not span it)"),
    ("crossover_hz", ("change",), "Hz", "gain crossover of the loop with the new plant"),
    ("phase_margin_deg", ("change",), "deg", "phase margin"),
    ("gain_margin", ("change",), "", "gain margin (linear)"),
    ("phase_crossover_hz", ("change",), "Hz", "phase crossover"),
    ("max_pole_magnitude", ("change",), "", "largest closed-loop pole magnitude"),
))  # fmt: skip

#: The loop analysis: attributes of ``/model``, datasets of ``/model/changes``.
MARGINS: tuple[str, ...] = ("crossover_hz", "phase_margin_deg", "gain_margin",
                            "phase_crossover_hz", "max_pole_magnitude")  # fmt: skip

_STAT = ("level", "task", "parameter")

#: ``/sweep``: a Monte Carlo sweep, L points x R realizations.
SWEEP: tuple[Dataset, ...] = tuple(Dataset("sweep", *row) for row in (
    ("noise_variance", ("level",), "m^2", "the noise variance at each point"),
    ("parameter", (), "", "the swept config key (noise.variance for sweep noise)"),
    ("values", ("level",), "", "the swept values (numbers or words)"),
    ("theta", ("level", "realization", "task", "parameter"), "theta", "every estimate"),
    ("rms_error", ("level", "realization", "task"), "m", "RMS positioning error per task"),
    ("failed_at", ("level", "realization"), "", "first non-finite sample, -1 where finite"),
    ("theta_noise_free", _STAT, "theta", "the estimates of one noise-free run (per value of a "
     "parameter sweep)"),
    ("reference", _STAT, "theta", "what biases are measured against: theta0, or the noise-free "
     "estimate (attribute bias_reference)"),
    ("theta_mean", _STAT, "theta", "Monte Carlo mean over the finite realizations"),
    ("theta_std", _STAT, "theta", "Monte Carlo standard deviation"),
    ("theta_standard_error", _STAT, "theta", "standard error of the mean"),
    ("theta_mean_interval", (*_STAT, "bound"), "theta", "99.7 % interval of the mean"),
    ("theta_interval", (*_STAT, "bound"), "theta", "central 99.7 % of the estimates"),
    ("theory", _STAT, "theta", "first-order theory of the mean (docs/theory.md §3-§4); NaN "
     "where none applies"),
    ("theory_std", _STAT, "theta", "first-order theory of the standard deviation"),
    ("relative_bias", _STAT, "1", "theta_mean / reference - 1 (NaN where the reference is 0)"),
    ("theory_relative_bias", _STAT, "1", "theory / reference - 1"),
    ("bias", _STAT, "theta", "theta_mean - reference"),
    ("theory_bias", _STAT, "theta", "theory - reference"),
    ("rms_error_mean", ("level", "task"), "m", "mean RMS positioning error"),
    ("count", ("level",), "", "realizations that stayed finite"),
    ("theta_true", ("level", "parameter"), "theta", "theta0 where the basis spans the plant "
     "(per value of a parameter sweep)", False),
    ("theory_curve_variance", ("curve",), "m^2", "a dense log grid over the swept variances "
     "(noise sweeps with a theory)", False),
    ("theory_curve", ("curve", "task", "parameter"), "theta", "the theory's mean on that grid",
     False),
    ("theory_noise_share", ("level", "task"), "1", "the noise's first-order share of the "
     "normal (IV) matrix the theory linearises around; above 0.1 the theory does not apply",
     False),
    ("theory_mean_applies", ("level", "task"), "", "1 where the theory's mean applies by its "
     "own measure (an expansion in the noise: where theory_noise_share <= 0.1; least squares' "
     "ratio of expectations: everywhere), 0 where not", False),
    ("theory_std_applies", ("level", "task"), "", "1 where the theory's spread applies "
     "(theory_noise_share <= 0.1), 0 where not", False),
    ("crb_std", _STAT, "theta", "Cramer-Rao bound of each task's estimate as a standard "
     "deviation (docs/theory.md §8), NaN where the basis does not span the plant", False),
    ("efficiency", _STAT, "1", "theta_std / crb_std: 1 for an efficient estimator", False),
))  # fmt: skip

#: The short names of :class:`ffopt.Sweep` for its statistics (``sweep.mean`` is
#: ``/sweep/theta_mean``).
SWEEP_ALIASES: dict[str, str] = {"mean": "theta_mean", "std": "theta_std",
                                 "standard_error": "theta_standard_error",
                                 "mean_interval": "theta_mean_interval",
                                 "interval": "theta_interval"}  # fmt: skip

#: Every group's datasets, by group.
GROUPS: dict[str, tuple[Dataset, ...]] = {"signals": SIGNALS, "tasks": TASKS, "model": MODEL,
                                          "model/changes": CHANGES, "sweep": SWEEP}  # fmt: skip
