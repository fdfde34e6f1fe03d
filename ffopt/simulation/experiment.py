"""An experiment (what the user asked for) and its prepared loop (what gets simulated)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ffopt.errors import InputError, RunFailure
from ffopt.estimators.base import Estimator
from ffopt.feedforward import (
    BasisFunction,
    FeedforwardDesign,
    TrueParameter,
    basis_matrix,
    difference_matrix,
    normalized_plant,
    structural_parameter,
    true_parameter,
)
from ffopt.feedforward.basis import MAX_FILTER_TAPS
from ffopt.lti import DiscreteTF, LoopMargins, loop_margins
from ffopt.reference.base import Reference, ReferenceSignal
from ffopt.statespace import DeltaStateSpace
from ffopt.systems.base import LinearSystem

#: ``shaper`` value meaning C_r = B, the normalised plant numerator (Definition 2).
PLANT_NUMERATOR = "plant_numerator"
#: ``shaper`` value meaning the rigid body's normalised numerator ``(q^-1 + q^-2) / 2`` (eq. 37
#: with B(1) = 1): well-conditioned at any sample rate, exact for a rigid body, a model of the
#: low-frequency part of a flexible plant (docs/theory.md §2).
RIGID_BODY = "rigid_body"
RIGID_BODY_SHAPER = (0.0, 0.5, 0.5)
#: ``sum |b_i| / |B(1)|`` above which a shaper loses digits to cancellation (ubar = B(q) u).
SHAPER_CONDITION_LIMIT = 1e3


@dataclass(frozen=True)
class PlantChange:
    """The plant in force from task ``from_task`` (counted from 1) or from ``at_time`` seconds
    after the start on (config ``plant.changes``); the loop's memory carries over."""

    plant: LinearSystem
    from_task: int | None = None
    at_time: float | None = None

    def start(self, sample_time: float, task_starts: np.ndarray) -> int:
        """The first sample of this plant: the task's first sample, or the first sample at or
        after ``at_time`` (a time within 1e-9 of a sample instant is that sample)."""
        if self.from_task is not None:
            return int(task_starts[self.from_task - 1])
        return int(np.ceil(self.at_time / sample_time - 1e-9))


@dataclass(frozen=True)
class Experiment:
    """A fully specified run; built from the resolved config, nothing else."""

    name: str
    seed: int
    sample_time: float
    plant: LinearSystem
    feedback: LinearSystem
    basis: tuple[BasisFunction, ...]
    shaper: str | tuple[float, ...]
    theta_init: tuple[float, ...]
    reference: Reference
    noise_variance: float
    estimator: Estimator
    plant_changes: tuple[PlantChange, ...] = ()

    def describe(self) -> dict[str, str | bool]:
        """What each part says of itself, stored with every result (the report reads these and
        never rebuilds the core): one line per part, and the estimator's procedure flags."""
        est = self.estimator
        changes = len(self.plant_changes)
        return {
            "plant_description": self.plant.describe()
            + (f"; changes {changes} time{'s' if changes > 1 else ''}" if changes else ""),
            "feedback_description": self.feedback.describe(),
            "reference_description": self.reference.describe(),
            "estimator_description": est.describe(),
            "procedure": est.mode,
            "method_label": est.short_label,
            "estimates": bool(est.estimates),
            "recursive": bool(est.recursive),
            "covariance_band": bool(est.covariance_band),
        }


@dataclass(frozen=True)
class PlantSegment:
    """One plant of a run whose plant changes: from sample ``start`` (in task ``task``,
    0-based) until the next change."""

    start: int
    task: int
    plant: DiscreteTF
    #: ``a``: A normalised to the run's shaper, None when the shaper is not a multiple of B
    denominator: np.ndarray | None
    #: the basis' fit to ``a`` (None without ``a``); theta0 where it is exact
    theta_projection: TrueParameter | None
    margins: LoopMargins | None  # None in open loop
    #: the same plant in the delta form the kernel runs (ffopt.statespace)
    state_space: DeltaStateSpace | None = None

    @property
    def theta_true(self) -> np.ndarray | None:
        proj = self.theta_projection
        return proj.theta if proj is not None and proj.exact else None


@dataclass(frozen=True)
class PreparedLoop:
    """Discrete models, feedforward, sampled reference and loop analysis of an experiment."""

    experiment: Experiment
    discrete_plant: DiscreteTF  # P(q) = B/A, monic den, strictly proper
    discrete_feedback: DiscreteTF  # C_fb(q); zero in open loop
    feedforward: FeedforwardDesign
    reference: ReferenceSignal
    r_shaped: np.ndarray  # C_r r
    r_basis: np.ndarray  # (N, n_a): Psi(q) r
    margins: LoopMargins | None  # None in open loop
    open_loop: bool
    #: the plants after each change (``plant.changes``), in order; empty for a fixed plant
    changes: tuple[PlantSegment, ...] = ()
    #: plant and controller in the loop's numerical form (ffopt.statespace): what the kernel
    #: simulates and the margins, poles and theory are computed from
    plant_state_space: DeltaStateSpace | None = None
    feedback_state_space: DeltaStateSpace | None = None
    #: set on the kernel's copy only (ffopt.simulation.coordinates.kernel_coordinates): each
    #: regressor divided by this power of two; None in the user's units
    regressor_scale: np.ndarray | None = None

    @property
    def n_samples(self) -> int:
        return self.reference.r.size

    @property
    def segments(self) -> tuple[PlantSegment, ...]:
        """Every plant of the run, the configured one first (start 0)."""
        ff = self.feedforward
        first = PlantSegment(0, 0, self.discrete_plant, ff.denominator, ff.theta_projection,
                             self.margins, self.plant_state_space)  # fmt: skip
        return (first, *self.changes)

    def theta_true_per_task(self) -> np.ndarray | None:
        """(n_tasks, n_a): theta0 of the plant in force at each task's last sample, or None
        where some plant of the run has no theta0 (the basis does not span it)."""
        segments = self.segments
        if any(seg.theta_true is None for seg in segments):
            return None
        last = self.reference.task_starts[1:] - 1
        starts = np.array([seg.start for seg in segments])
        which = np.searchsorted(starts, last, side="right") - 1
        return np.stack([segments[i].theta_true for i in which])

    @property
    def n_params(self) -> int:
        return self.feedforward.basis.shape[0]


def matching_denominator(shaper: np.ndarray, plant: DiscreteTF) -> np.ndarray | None:
    """``c A`` when the shaper is ``c B`` for the plant ``B/A`` (then ``C_ff = c A`` inverts
    the plant exactly, and ``ubar = c A(q) y0``); None when it is not, or B cannot be
    normalised."""
    try:
        b_norm, a_norm = normalized_plant(plant)
    except ValueError:
        return None
    # C_ff C_r^-1 = P^-1 has a polynomial solution iff C_r = c B; then C_ff = c A.
    n = max(shaper.size, b_norm.size)
    s, b = np.pad(shaper, (0, n - shaper.size)), np.pad(b_norm, (0, n - b_norm.size))
    c = float(s @ b / (b @ b))
    if np.allclose(s, c * b, rtol=1e-10, atol=1e-14 * np.max(np.abs(s))):
        return c * a_norm
    return None


def _shaper(experiment: Experiment, plant: DiscreteTF) -> tuple[np.ndarray, np.ndarray | None]:
    """Shaper coefficients and the plant denominator matching it (None if no theta0 exists).

    Raises ValueError when the shaper is the plant numerator of a plant that has none usable.
    """
    try:
        b_norm, a_norm = normalized_plant(plant)
    except ValueError:
        if experiment.shaper == PLANT_NUMERATOR:
            raise
        b_norm = a_norm = None
    if experiment.shaper == PLANT_NUMERATOR:
        return b_norm, a_norm
    given = RIGID_BODY_SHAPER if experiment.shaper == RIGID_BODY else experiment.shaper
    shaper = np.asarray(given, dtype=float)
    if b_norm is None:
        return shaper, None
    return shaper, matching_denominator(shaper, plant)


def _budget_problem(experiment: Experiment) -> tuple[tuple, str] | None:
    """The run's length and memory, before anything is allocated (ffopt.budget)."""
    from ffopt.budget import gib, memory_limit, run_bytes

    ts = experiment.sample_time
    try:
        n = experiment.reference.n_samples(ts)
    except (ArithmeticError, ValueError):
        return (("reference",), "the motion profile cannot be computed for these limits and "
                "distances (overflow); use physical values")  # fmt: skip
    need = run_bytes(n, len(experiment.basis))
    limit, source = memory_limit()
    if not need <= limit:
        return (("tasks",), f"the run needs {n:.3g} samples, about {gib(need)} of memory, above "
                f"the limit of {gib(limit)} ({source}; set FFOPT_MEMORY_LIMIT to change it): "
                f"fewer tasks ({getattr(experiment.reference, 'tasks', '?')}), shorter moves or "
                f"dwells (reference), or a "
                f"longer sample_time ({ts:g} s)")  # fmt: skip
    return None


def _rests_without_input(plant: DiscreteTF) -> bool:
    """An integrator (A(1) = 0): resting anywhere takes no input."""
    return abs(float(np.sum(plant.den))) <= 1e-12 * float(np.sum(np.abs(plant.den)))


def _change_problems(experiment: Experiment) -> list[tuple[tuple, str]]:
    """Plant changes: when each starts (in order, inside the run) and whether its plant can be
    simulated in this loop."""
    problems: list[tuple[tuple, str]] = []
    if not experiment.plant_changes:
        return problems
    ts = experiment.sample_time
    n_tasks = experiment.reference.tasks
    task_starts = experiment.reference.task_starts(ts)
    n_samples = int(task_starts[-1])
    previous, previous_name = 0, "the start"
    for i, change in enumerate(experiment.plant_changes):
        path = ("plant", "changes", i)
        if change.from_task is not None:
            if not 2 <= change.from_task <= n_tasks:
                problems.append(((*path, "from_task"), f"must be between 2 and tasks ({n_tasks}) "
                                 "(task 1 runs the plant itself)"))  # fmt: skip
                continue
            name = f"task {change.from_task}"
        else:
            name = f"t = {change.at_time:g} s"
        first = change.start(ts, task_starts)
        if change.at_time is not None:
            if not 0 < first < n_samples:
                problems.append(((*path, "at_time"), f"must lie inside the run (0 < at_time < "
                                 f"{n_samples * ts:g} s) and after its first sample"))  # fmt: skip
                continue
        if first <= previous:
            key = "from_task" if change.from_task is not None else "at_time"
            problems.append(((*path, key), f"{name} is not after {previous_name}: list the "
                             "changes in the order they happen"))  # fmt: skip
        previous, previous_name = first, name
        plant = _sampled(change.plant, ts)
        if plant is None:
            problems.append(((*path, "plant"), _not_finite("plant")))
            continue
        if not plant.strictly_proper:
            problems.append((path, "the discrete plant must be strictly proper (num[0] == 0)"))
        elif float(experiment.reference.start) != 0.0 and not _rests_without_input(plant):
            message = "reference.start is not 0, so every plant needs an integrator (A(1) = 0)"
            problems.append((path, message + ": resting there would need an input"))
    return problems


def _sampling_overflows(sample_time: float) -> tuple[tuple, str]:
    return (("sample_time",), f"{sample_time:g} s: sampling the loop overflows double "
            "precision (powers of the sample time beyond 1e308: a sample time far beyond the "
            "loop's time constants)")  # fmt: skip


#: What sampling a model raises where its numbers leave double precision: inf or NaN reaching
#: LAPACK (np.roots, eigenvalues) or the balancing (FloatingPointError).  A float power's
#: OverflowError is left to :func:`input_problems`: it is the sample time's.
NOT_REPRESENTABLE = (FloatingPointError, ZeroDivisionError, np.linalg.LinAlgError)


def _sampled(system, sample_time: float):
    """``system``'s discrete transfer function at this sample time, or None where it or the
    delta state space is not finite, or cannot be computed for numbers that leave double
    precision."""
    try:
        tf = system.discretize(sample_time)
        ss = system.state_space(sample_time)
    except NOT_REPRESENTABLE:
        return None
    parts = (tf.num, tf.den, ss.delta, ss.b, ss.c, [ss.d])
    finite = all(np.all(np.isfinite(np.asarray(p, dtype=float))) for p in parts)
    return tf if finite else None


def _not_finite(what: str) -> str:
    return (
        f"the sampled {what} is numerically zero or not finite (its coefficients under- or "
        "overflow double precision): use physical values (mass, gains, frequencies)"
    )


def input_problems(experiment: Experiment) -> list[tuple[tuple, str]]:
    """Everything that makes an experiment inconsistent, as (config path, message) pairs.

    The one place these checks live: :func:`prepare` raises them, and the config loader
    reports them at their lines in the file.  Python's float power raises OverflowError where
    numpy's gives inf (``Ts**2`` of a mass at ``Ts = 1e300``, ``Ts**4`` of a snap basis at
    1e80): that is the sample time's problem.
    """
    try:
        return _problems(experiment)
    except OverflowError:
        return [_sampling_overflows(experiment.sample_time)]


def _problems(experiment: Experiment) -> list[tuple[tuple, str]]:
    problems: list[tuple[tuple, str]] = []
    budget = _budget_problem(experiment)
    if budget:
        return [budget]
    n_basis, n_theta = len(experiment.basis), len(experiment.theta_init)
    if n_theta != n_basis:
        message = f"has {n_theta} values but feedforward.basis has {n_basis} functions"
        problems.append((("feedforward", "theta_init"), message))
    ts = experiment.sample_time
    plant = _sampled(experiment.plant, ts)
    if plant is None or not np.any(plant.num):
        return [*problems, (("plant",), _not_finite("plant"))]
    if _sampled(experiment.feedback, ts) is None:
        return [*problems, (("feedback",), _not_finite("feedback controller"))]
    if not plant.strictly_proper:
        message = "the discrete plant must be strictly proper (num[0] == 0): the loop computes "
        problems.append((("plant", "num"), message + "y(k) before u(k)"))
        return problems
    try:
        shaper, _ = _shaper(experiment, plant)
    except ValueError as exc:
        return [*problems, (("feedforward", "shaper"), str(exc))]
    taps = max(np.asarray(b.coefficients(experiment.sample_time)).size for b in experiment.basis)
    too_long = (f"more than {MAX_FILTER_TAPS} (the compiled kernel is specialised on each "
                "filter length; longer filters take minutes to compile)")  # fmt: skip
    if taps > MAX_FILTER_TAPS:
        message = f"a basis function has {taps} coefficients, {too_long}"
        problems.append((("feedforward", "basis"), message))
    if shaper.size > MAX_FILTER_TAPS:
        problems.append((("feedforward", "shaper"), f"has {shaper.size} coefficients, {too_long}"))
    if taps > MAX_FILTER_TAPS or shaper.size > MAX_FILTER_TAPS:
        return problems
    problems += [(("estimator", *path), message)
                 for path, message in experiment.estimator.problems(taps)]  # fmt: skip
    # the loop runs relative to reference.start, which is exact when resting there takes no
    # input (an integrator, A(1) = 0) and r_s rests there too (C_r(1) = 1)
    start = float(experiment.reference.start)
    if start != 0.0 and not _rests_without_input(plant):
        message = "must be 0 for a plant without an integrator (A(1) != 0): resting at "
        problems.append((("reference", "start"), message + "another position needs an input"))
    elif start != 0.0 and abs(float(np.sum(shaper)) - 1.0) > 1e-12:
        message = "must be 0 unless the shaper has unit DC gain (coefficients summing to 1): "
        problems.append((("reference", "start"), message + "r_s would not rest at start"))
    if experiment.estimator.estimates and shaper[0] != 0.0:
        message = "the first coefficient must be 0 when estimating, since ubar(k) = B(q) u(k)"
        problems.append((("feedforward", "shaper"), message + " may use past inputs only"))
    return problems + _change_problems(experiment)


def prepare(experiment: Experiment) -> PreparedLoop:
    """Discretise, build the feedforward, sample the reference and check the loop.

    Raises :class:`InputError` for inconsistent models (:func:`input_problems`) and
    :class:`RunFailure` for an unstable closed loop.
    """
    problems = input_problems(experiment)
    if problems:
        lines = [f"{'.'.join(map(str, path))}: {message}" for path, message in problems]
        raise InputError(lines[0], lines=lines)
    try:
        return _prepare(experiment)
    except OverflowError:  # a power of the sample time input_problems did not take
        path, message = _sampling_overflows(experiment.sample_time)
        raise InputError(f"{path[0]}: {message}") from None


def _prepare(experiment: Experiment) -> PreparedLoop:
    """:func:`prepare` of an experiment :func:`input_problems` found consistent."""
    ts = experiment.sample_time
    plant = experiment.plant.discretize(ts)
    feedback = experiment.feedback.discretize(ts)
    plant_ss = experiment.plant.state_space(ts)
    feedback_ss = experiment.feedback.state_space(ts)
    open_loop = feedback_ss.is_zero  # C_fb = 0, however it was written
    shaper, denominator = _shaper(experiment, plant)
    basis = basis_matrix(experiment.basis, ts)
    theta_init = np.asarray(experiment.theta_init, dtype=float)
    projection = _theta_reference(experiment.plant, experiment, shaper, denominator, basis)
    design = FeedforwardDesign(
        shaper=shaper,
        basis=basis,
        basis_names=tuple(b.name for b in experiment.basis),
        theta_init=theta_init,
        # theta0 exists only where A lies in the span of the basis (Corollary 1)
        theta_true=projection if projection is not None and projection.exact else None,
        theta_projection=projection,
        denominator=denominator,
        difference_basis=difference_matrix(experiment.basis, ts),
    )
    _warn_if_ill_conditioned(shaper, experiment)
    reference = experiment.reference.sample(ts)
    r = reference.r
    r_shaped = np.convolve(r, shaper)[: r.size]  # C_r r, FIR with zero initial conditions
    r_basis = np.stack([np.convolve(r, row)[: r.size] for row in basis], axis=1)  # Psi(q) r
    margins = _checked_margins(plant_ss, feedback_ss, open_loop, "")
    changes = []
    for i, change in enumerate(experiment.plant_changes):
        changed = change.plant.discretize(ts)
        changed_ss = change.plant.state_space(ts)
        start = change.start(ts, reference.task_starts)
        a = matching_denominator(shaper, changed)
        changes.append(PlantSegment(
            start=start,
            task=int(np.searchsorted(reference.task_starts, start, side="right")) - 1,
            plant=changed,
            denominator=a,
            theta_projection=_theta_reference(change.plant, experiment, shaper, a, basis),
            margins=_checked_margins(changed_ss, feedback_ss, open_loop, f"plant.changes.{i}: "),
            state_space=changed_ss,
        ))  # fmt: skip
    spans = design.theta_true is not None and all(
        c.theta_projection is not None and c.theta_projection.exact for c in changes
    )
    problems = [(("estimator", *path), message)
                for path, message in experiment.estimator.model_problems(spans)]  # fmt: skip
    if problems:
        lines = [f"{'.'.join(map(str, path))}: {message}" for path, message in problems]
        raise InputError(lines[0], lines=lines)
    return PreparedLoop(
        experiment=experiment,
        discrete_plant=plant,
        discrete_feedback=feedback,
        feedforward=design,
        reference=reference,
        r_shaped=np.ascontiguousarray(r_shaped),
        r_basis=np.ascontiguousarray(r_basis),
        margins=margins,
        open_loop=open_loop,
        changes=tuple(changes),
        plant_state_space=plant_ss,
        feedback_state_space=feedback_ss,
    )


def shaper_condition(shaper: np.ndarray) -> float:
    """``sum |b_i| / |B(1)|``: how much ``ubar = B(q) u`` and ``C_r r`` cancel (1 for a shaper
    of non-negative coefficients; about 2e5 for the plant numerator of a two-mode plant at
    10 kHz)."""
    dc = abs(float(np.sum(shaper)))
    return float(np.sum(np.abs(shaper))) / dc if dc > 0 else math.inf


def _warn_if_ill_conditioned(shaper: np.ndarray, experiment: Experiment) -> None:
    condition = shaper_condition(shaper)
    if condition > SHAPER_CONDITION_LIMIT:
        import warnings

        from ffopt.errors import ConditioningWarning

        hint = (" (shaper: rigid_body is well-conditioned at any rate)"
                if experiment.shaper == PLANT_NUMERATOR else "")  # fmt: skip
        warnings.warn(
            f"feedforward.shaper: its coefficients sum to {condition:.3g} times its DC gain, so "
            f"ubar = B(q) u and C_r r lose about {math.log10(condition):.0f} digits to "
            f"cancellation{hint}",
            ConditioningWarning,
            stacklevel=3,
        )


def _theta_reference(
    system: LinearSystem,
    experiment: Experiment,
    shaper: np.ndarray,
    denominator: np.ndarray | None,
    basis: np.ndarray,
) -> TrueParameter | None:
    """theta0 from the plant's structure where it has one and the basis spans it (exact at
    every sample rate), else the least-squares fit of the basis to ``a``'s coefficients; None
    without ``a`` (the shaper is not a multiple of B)."""
    if denominator is None:
        return None
    form_of = getattr(system, "difference_form", None)
    form = form_of(experiment.sample_time) if form_of is not None else None
    scale = 1.0 if experiment.shaper == PLANT_NUMERATOR else float(np.sum(shaper))  # c of c B
    exact = structural_parameter(form, experiment.basis, scale)
    return exact if exact is not None else true_parameter(denominator, basis)


def _instability(magnitude: float) -> str:
    """The unstable loop's largest pole magnitude in words: digits enough to show it is not
    below 1, and a pole on the unit circle called marginal."""
    if not math.isfinite(magnitude):
        return "unstable: a closed-loop pole is not finite (the loop over- or underflows)"
    if magnitude > 1 + 1e-6:
        return f"unstable: largest closed-loop pole magnitude {magnitude:.6g} > 1"
    if magnitude == 1.0:
        return ("marginally stable at best: a closed-loop pole on the unit circle (magnitude 1 "
                "to double precision)")  # fmt: skip
    sign = "+" if magnitude > 1 else "-"
    return (f"marginally stable or unstable: largest closed-loop pole magnitude 1 {sign} "
            f"{abs(magnitude - 1):.2g}, on the unit circle to within rounding")  # fmt: skip


def _checked_margins(plant: DeltaStateSpace, feedback: DeltaStateSpace, open_loop: bool,
                     where: str) -> LoopMargins | None:  # fmt: skip
    """The loop's margins with this plant (None in open loop); RunFailure if it is unstable."""
    if open_loop:
        return None
    try:
        margins = loop_margins(plant, feedback)
    except OverflowError as exc:
        raise InputError(f"{where}plant, feedback: {exc}") from None
    if not margins.closed_loop_stable:
        raise RunFailure(f"{where}the closed loop is {_instability(margins.max_pole_magnitude)} "
                         "(check plant and feedback)")  # fmt: skip
    return margins
