"""The config's pydantic models; each maps itself to the core (``to_core``) and reports the
problems that per-field validation cannot express (``problems``, paths relative to itself).

A discriminated union per pluggable part (``kind`` for systems and references, ``mode`` for
estimators): adding a part is one model here, beside its core module.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StrictBool,
    StrictInt,
    ValidationError,
    WrapValidator,
    model_validator,
)

from ffopt.estimators import (
    BatchInstrumentalVariables,
    BatchLeastSquares,
    NoEstimator,
    RecursiveInstrumentalVariables,
    RecursiveLeastSquares,
)
from ffopt.feedforward.basis import DERIVATIVE_ORDERS, DifferenceBasis, PolynomialBasis
from ffopt.instruments import DelayedRegressor, ReferenceRegressor
from ffopt.reference import Limits, Move, PointToPointSequence
from ffopt.simulation.experiment import PLANT_NUMERATOR, Experiment, PlantChange
from ffopt.systems import (
    ContinuousTransferFunction,
    DiscreteTransferFunction,
    FlexibleMode,
    FlexiblePlant,
    NoFeedback,
    RigidBodyMass,
)

Problems = list[tuple[tuple, str]]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    def problems(self) -> Problems:
        return []


PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Coefficients = Annotated[list[FiniteFloat], Field(min_length=1)]
Discretization = Literal["zoh", "tustin"]


def _trim(c: list[float]) -> list[float]:
    """Drop leading zeros (descending powers of s)."""
    i = 0
    while i < len(c) - 1 and c[i] == 0.0:
        i += 1
    return c[i:]


# ---------------------------------------------------------------- plant and feedback
def _huge(c: list[float]) -> bool:
    """Coefficients beyond 1e100 overflow the loop's double arithmetic (products, margins)."""
    return any(abs(x) > 1e100 for x in c)


class _Continuous(_Model):
    num: Coefficients
    den: Coefficients

    def problems(self) -> Problems:
        for key in ("num", "den"):
            if _huge(getattr(self, key)):
                return [((key,), "a coefficient above 1e100 in magnitude overflows the loop")]
        if not any(self.den):
            return [(("den",), "must have a non-zero coefficient")]
        if len(_trim(self.num)) > len(_trim(self.den)):
            return [(("num",), "improper: degree of num exceeds degree of den")]
        return []

    def to_core(self) -> ContinuousTransferFunction:
        return ContinuousTransferFunction(tuple(self.num), tuple(self.den), self.discretization)


class _Discrete(_Model):
    num: Coefficients
    den: Coefficients

    def problems(self) -> Problems:
        for key in ("num", "den"):
            if _huge(getattr(self, key)):
                return [((key,), "a coefficient above 1e100 in magnitude overflows the loop")]
        if not any(self.den):
            return [(("den",), "must have a non-zero coefficient")]
        if self.den[0] == 0.0:
            return [(("den",), "den[0] must be non-zero (causal system)")]
        return []

    def to_core(self) -> DiscreteTransferFunction:
        return DiscreteTransferFunction(tuple(self.num), tuple(self.den))


class PlantChangeConfig(BaseModel):
    """From a task or time on, the listed plant fields take new values (``plant.changes``)."""

    model_config = ConfigDict(extra="allow", frozen=True)

    from_task: Annotated[StrictInt, Field(ge=1)] | None = Field(
        None, description="the first task with the new plant, counted from 1"
    )
    at_time: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = Field(
        None, description="the time of the change [s] from the start of the run"
    )

    def problems(self) -> Problems:
        if (self.from_task is None) == (self.at_time is None):
            return [((), "give exactly one of from_task and at_time")]
        return []

    @property
    def fields(self) -> dict:
        """The plant fields this change sets."""
        return dict(self.model_extra or {})


class _Changing(_Model):
    """A plant that may change during the run: ``changes`` lists, in order, when and which of
    its fields take new values (the rest stay); the loop's memory carries over."""

    changes: list[PlantChangeConfig] | None = Field(
        None, min_length=1, max_length=1000, description="plant changes during the run, in order"
    )

    def _changed(self, change: PlantChangeConfig):
        """The plant after ``change``: validated, or the ValidationError."""
        merged = {**self.model_dump(exclude={"changes"}, exclude_none=True), **change.fields}
        try:
            return type(self).model_validate(merged)
        except ValidationError as exc:
            return exc

    def problems(self) -> Problems:
        out = super().problems()
        for i, change in enumerate(self.changes or []):
            here = ("changes", i)
            out += [((*here, *p), m) for p, m in change.problems()]
            for key in ("kind", "changes"):
                if key in change.fields:
                    out.append(((*here, key), "a change keeps the plant's kind and lists no "
                                "changes of its own"))  # fmt: skip
            if not change.fields:
                out.append((here, "lists no plant field to change (e.g. mass, num, modes)"))
            if any(p[:2] == here for p, _ in out):
                continue
            plant = self._changed(change)
            if isinstance(plant, ValidationError):
                for err in plant.errors():
                    where = tuple(err["loc"])
                    message = err["msg"].removeprefix("Value error, ")
                    if err["type"] == "extra_forbidden":
                        message = f"is not a setting of kind {self.kind!r}"
                    out.append(((*here, *where), message))
            else:
                out += [((*here, *p), m) for p, m in plant.problems()]
        return out

    def changed_plants(self) -> list:
        """The plant models after each change, in order (call on a valid config only)."""
        return [self._changed(change) for change in self.changes or []]

    def core_changes(self) -> tuple[PlantChange, ...]:
        return tuple(
            PlantChange(plant.to_core(), change.from_task, change.at_time)
            for change, plant in zip(self.changes or [], self.changed_plants(), strict=True)
        )


class MassPlantConfig(_Changing):
    """Rigid body ``1/(m s^2)``, sampled ZOH-exactly (eq. 37)."""

    kind: Literal["mass"]
    mass: PositiveFloat = Field(description="mass m [kg]")

    def to_core(self) -> RigidBodyMass:
        return RigidBodyMass(self.mass)


class ModeConfig(_Model):
    """One flexible mode of eq. (36): ``(gain + velocity_gain s) / (s^2 + 2 zeta w s + w^2)``."""

    frequency: PositiveFloat = Field(description="undamped natural frequency [Hz]")
    damping: Annotated[float, Field(ge=0, allow_inf_nan=False)] = Field(
        description="damping ratio zeta (>= 0)"
    )
    gain: FiniteFloat = Field(description="modal gain [m/(N s^2)], e.g. 1/m of the mode")
    velocity_gain: FiniteFloat = Field(0.0, description="gain of the s term [m/(N s)]")

    def to_core(self) -> FlexibleMode:
        return FlexibleMode(self.frequency, self.damping, self.gain, self.velocity_gain)


class FlexiblePlantConfig(_Changing):
    """A rigid body plus flexible modes, eq. (36), sampled ZOH-exactly."""

    kind: Literal["flexible"]
    mass: PositiveFloat = Field(description="rigid-body mass m [kg]")
    modes: list[ModeConfig] = Field(min_length=1)

    def nyquist_problems(self, sample_time: float) -> Problems:
        nyquist = 0.5 / sample_time
        return [
            (("modes", i, "frequency"), f"{m.frequency:g} Hz is not below the Nyquist frequency "
             f"{nyquist:g} Hz of sample_time {sample_time:g} s: the mode cannot be sampled")
            for i, m in enumerate(self.modes)
            if m.frequency >= nyquist
        ]  # fmt: skip

    def to_core(self) -> FlexiblePlant:
        return FlexiblePlant(self.mass, tuple(m.to_core() for m in self.modes))


class TransferFunctionPlantConfig(_Changing, _Continuous):
    """Continuous ``num(s)/den(s)``, descending powers of s, sampled by ZOH."""

    kind: Literal["transfer_function"]
    discretization: Discretization = "zoh"

    def problems(self) -> Problems:
        if self.discretization == "tustin":
            return [
                (
                    ("discretization",),
                    "tustin cannot sample a plant: the bilinear map makes a strictly proper "
                    "plant biproper (num[0] != 0), so y(k) would depend on u(k), which the "
                    "loop computes after y(k); use zoh (exact for a plant driven through a "
                    "zero-order hold)",
                )
            ]
        return super().problems()


class DiscretePlantConfig(_Changing, _Discrete):
    """Discrete ``num/den`` in powers of q^-1 (must be strictly proper: num[0] == 0)."""

    kind: Literal["discrete"]


class TransferFunctionFeedbackConfig(_Continuous):
    """Continuous controller ``num(s)/den(s)``, e.g. eq. (38)."""

    kind: Literal["transfer_function"]
    discretization: Discretization = "tustin"


class DiscreteFeedbackConfig(_Discrete):
    kind: Literal["discrete"]


class NoFeedbackConfig(_Model):
    """Open loop: the feedforward alone drives the plant."""

    kind: Literal["none"]

    def to_core(self) -> NoFeedback:
        return NoFeedback()


PlantConfig = Annotated[
    MassPlantConfig | FlexiblePlantConfig | TransferFunctionPlantConfig | DiscretePlantConfig,
    Field(discriminator="kind"),
]
FeedbackConfig = Annotated[
    TransferFunctionFeedbackConfig | DiscreteFeedbackConfig | NoFeedbackConfig,
    Field(discriminator="kind"),
]


# ---------------------------------------------------------------- feedforward
def _one_message(message: str):
    """Collapse a union's per-member errors into one readable message."""

    def validate(value, handler):
        try:
            return handler(value)
        except ValidationError:
            raise ValueError(message) from None

    return WrapValidator(validate)


BasisName = Literal["position", "velocity", "acceleration", "jerk", "snap"]
BasisEntry = Annotated[
    BasisName | Coefficients,
    _one_message(f"must be one of {', '.join(DERIVATIVE_ORDERS)} or a list of q^-1 coefficients"),
]
Shaper = Annotated[
    Literal["plant_numerator"] | Coefficients,
    _one_message("must be 'plant_numerator' or a list of q^-1 coefficients"),
]


class FeedforwardConfig(_Model):
    """``C_r = B`` (shaper) and ``C_ff = Psi^T theta`` (Definition 2)."""

    basis: list[BasisEntry] = Field(min_length=1, description="basis functions psi_i (eq. 6)")
    shaper: Shaper = Field(PLANT_NUMERATOR, description="input shaper C_r (eq. 39)")
    theta_init: list[FiniteFloat] = Field(
        description="initial parameter, one value per basis function"
    )

    def problems(self) -> Problems:
        out: Problems = []
        for i, entry in enumerate(self.basis):
            if not isinstance(entry, str) and not any(entry):
                out.append((("basis", i), "all coefficients are zero: not a basis function"))
        if not isinstance(self.shaper, str) and not any(self.shaper):
            out.append((("shaper",), "all coefficients are zero: C_r = 0 gives no reference"))
        return out

    def basis_functions(self) -> tuple:
        return tuple(
            DifferenceBasis(entry, DERIVATIVE_ORDERS[entry])
            if isinstance(entry, str)
            else PolynomialBasis(f"psi{i + 1}", tuple(entry))
            for i, entry in enumerate(self.basis)
        )


# ---------------------------------------------------------------- reference
class LimitsConfig(_Model):
    velocity: PositiveFloat = Field(description="[m/s]")
    acceleration: PositiveFloat = Field(description="[m/s^2]")
    jerk: PositiveFloat = Field(description="[m/s^3]")
    snap: PositiveFloat = Field(description="[m/s^4]")

    def to_core(self) -> Limits:
        return Limits(self.velocity, self.acceleration, self.jerk, self.snap)


Dwell = Annotated[float, Field(ge=0, allow_inf_nan=False)]


class MoveConfig(_Model):
    """One task's move; missing limits or dwell take the reference's."""

    distance: FiniteFloat
    limits: LimitsConfig | None = None
    dwell: Dwell | None = None


class PointToPointConfig(_Model):
    """Fourth-order point-to-point moves, one per task: either one move (``distance``,
    ``limits``, ``dwell``) repeated, or the list ``moves`` taken cyclically, whose missing
    ``limits`` and ``dwell`` come from the reference's."""

    kind: Literal["point_to_point"]
    distance: FiniteFloat | None = Field(None, description="[m]; not with moves")
    limits: LimitsConfig | None = None
    dwell: Dwell | None = Field(None, description="settling time after each move [s]")
    alternate: StrictBool = Field(True, description="reverse every other move (back and forth)")
    start: FiniteFloat = 0.0
    moves: list[MoveConfig] | None = Field(
        None, min_length=1, description="per-task moves, repeated cyclically over the tasks"
    )

    def problems(self) -> Problems:
        out: Problems = []
        if self.moves is None:
            for key in ("distance", "limits", "dwell"):
                if getattr(self, key) is None:
                    out.append(((key,), "is required (or give moves)"))
            return out
        if self.distance is not None:
            out.append((("distance",), "is not used when moves is given: remove it"))
        for key in ("limits", "dwell"):
            missing = [i for i, m in enumerate(self.moves) if getattr(m, key) is None]
            if getattr(self, key) is None:
                out.extend(((("moves", i, key)), "is required (no reference default)")
                           for i in missing)  # fmt: skip
            elif not missing:
                out.append(((key,), f"is not used: every move sets its own {key}"))
        return out

    def to_core(self, tasks: int) -> PointToPointSequence:
        moves = self.moves or [MoveConfig(distance=self.distance)]
        core = tuple(
            Move(
                m.distance,
                (m.limits or self.limits).to_core(),
                self.dwell if m.dwell is None else m.dwell,
            )
            for m in moves
        )
        return PointToPointSequence(core, tasks, self.alternate, self.start)


ReferenceConfig = Annotated[PointToPointConfig, Field(discriminator="kind")]


# ---------------------------------------------------------------- noise and estimator
class NoiseConfig(_Model):
    variance: Annotated[float, Field(ge=0, allow_inf_nan=False)] = Field(
        description="sigma_v^2 of white Gaussian noise on y [m^2]"
    )


class NoEstimatorConfig(_Model):
    """A fixed feedforward: theta stays at theta_init."""

    mode: Literal["none"]

    def to_core(self) -> NoEstimator:
        return NoEstimator()


class ReferenceInstrumentConfig(_Model):
    """``z(k) = Psi(q) r_s(k)``: the regressor of perfect tracking (the default)."""

    kind: Literal["reference"]

    def to_core(self) -> ReferenceRegressor:
        return ReferenceRegressor()


class DelayedInstrumentConfig(_Model):
    """``z(k) = Psi(q) y_m(k - delay)``; ``delay`` at least the basis length."""

    kind: Literal["delayed"]
    delay: Annotated[StrictInt, Field(ge=1, le=10**6)] = Field(
        description="d [samples], at least the basis length"
    )

    def to_core(self) -> DelayedRegressor:
        return DelayedRegressor(self.delay)


InstrumentConfig = Annotated[
    ReferenceInstrumentConfig | DelayedInstrumentConfig, Field(discriminator="kind")
]


class _Estimating(_Model):
    """What every estimating mode shares: the method and, for IV, the instrument."""

    method: Literal["ls", "iv"] = Field("ls", description="least squares or instrumental variables")
    instrument: InstrumentConfig | None = Field(None, description="iv: default reference")

    @model_validator(mode="before")
    @classmethod
    def _default_instrument(cls, data):
        """Method iv without an instrument uses the reference instrument, written out so that
        the resolved config says which instrument ran."""
        if isinstance(data, dict) and data.get("method") == "iv" and data.get("instrument") is None:
            data = {**data, "instrument": {"kind": "reference"}}
        return data

    def problems(self) -> Problems:
        if self.method == "ls" and self.instrument is not None:
            return [(("instrument",), "is only used with method iv: remove it or set method: iv")]
        return []


class BatchEstimatorConfig(_Estimating):
    """Batch-to-batch estimation (Procedure 1): one estimate per task, used in the next."""

    mode: Literal["batch"]

    def to_core(self) -> BatchLeastSquares | BatchInstrumentalVariables:
        if self.method == "iv":
            return BatchInstrumentalVariables(self.instrument.to_core())
        return BatchLeastSquares()


class OnlineEstimatorConfig(_Estimating):
    """Online estimation during the task (Procedure 2): recursive LS or recursive IV."""

    mode: Literal["online"]
    forgetting: Annotated[float, Field(gt=0, le=1)] = Field(1.0, description="lambda")
    initial_covariance: PositiveFloat = Field(1e3, description="P0 = p0 I")
    initial_window: Annotated[StrictInt, Field(ge=0, le=10**9)] = Field(
        0, description="ls: samples for P(t0) = (Phi^T Phi)^-1; 0 uses P0 = p0 I"
    )
    covariance_limit: PositiveFloat | None = Field(
        None, description="bound on trace(P) (default trace(P0)); needs forgetting < 1"
    )
    update: Literal["always", "moving"] = Field(
        "always", description="update always, or only where Psi(q) r != 0 (not in dwells)"
    )

    def problems(self) -> Problems:
        out = super().problems()
        if self.covariance_limit is not None and self.forgetting == 1.0:
            out.append(
                (
                    ("covariance_limit",),
                    "has no effect with forgetting = 1 (P only shrinks): remove it or set "
                    "forgetting < 1",
                )
            )
        if self.method == "iv" and self.initial_window > 0:
            out.append((("initial_window",), "is available with method ls only"))
        return out

    def to_core(self) -> RecursiveLeastSquares | RecursiveInstrumentalVariables:
        if self.method == "iv":
            return RecursiveInstrumentalVariables(
                forgetting=self.forgetting,
                initial_covariance=self.initial_covariance,
                covariance_limit=self.covariance_limit,
                instrument=self.instrument.to_core(),
                update=self.update,
            )
        return RecursiveLeastSquares(
            forgetting=self.forgetting,
            initial_covariance=self.initial_covariance,
            initial_window=self.initial_window,
            covariance_limit=self.covariance_limit,
            update=self.update,
        )


EstimatorConfig = Annotated[
    NoEstimatorConfig | BatchEstimatorConfig | OnlineEstimatorConfig,
    Field(discriminator="mode"),
]


class Config(_Model):
    """A complete ffopt experiment."""

    name: Annotated[str, Field(min_length=1, max_length=100, pattern=r"^[A-Za-z0-9_.\-]+$")]
    seed: Annotated[StrictInt, Field(ge=0, lt=2**63)]
    sample_time: PositiveFloat = Field(description="Ts [s]")
    tasks: Annotated[StrictInt, Field(ge=1, le=10**7)]
    plant: PlantConfig
    feedback: FeedbackConfig
    feedforward: FeedforwardConfig
    reference: ReferenceConfig
    noise: NoiseConfig
    estimator: EstimatorConfig

    def problems(self) -> Problems:
        out = [
            ((key, *path), message)
            for key in ("plant", "feedback", "feedforward", "reference", "estimator")
            for path, message in getattr(self, key).problems()
        ]
        if isinstance(self.plant, FlexiblePlantConfig):
            out += [(("plant", *p), m) for p, m in self.plant.nyquist_problems(self.sample_time)]
            if not out:
                out += [(("plant", "changes", i, *p), m)
                        for i, plant in enumerate(self.plant.changed_plants())
                        for p, m in plant.nyquist_problems(self.sample_time)]  # fmt: skip
        return out

    def to_core(self) -> Experiment:
        ff = self.feedforward
        return Experiment(
            name=self.name,
            seed=self.seed,
            sample_time=self.sample_time,
            plant=self.plant.to_core(),
            feedback=self.feedback.to_core(),
            basis=ff.basis_functions(),
            shaper=ff.shaper if isinstance(ff.shaper, str) else tuple(ff.shaper),
            theta_init=tuple(ff.theta_init),
            reference=self.reference.to_core(self.tasks),
            noise_variance=self.noise.variance,
            estimator=self.estimator.to_core(),
            plant_changes=self.plant.core_changes(),
        )
