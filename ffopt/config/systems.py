"""The config's plant and feedback models (``plant``, ``feedback``): a union on ``kind`` each,
one model per kind beside its core module in :mod:`ffopt.systems`; plants may change during
the run (``plant.changes``)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictInt, ValidationError

from ffopt.config.base import (
    Coefficients,
    Context,
    Discretization,
    FiniteFloat,
    PositiveFloat,
    Problems,
    _Model,
    _trim,
)
from ffopt.simulation.experiment import PlantChange
from ffopt.systems import (
    ContinuousTransferFunction,
    DiscreteTransferFunction,
    FlexibleMode,
    FlexiblePlant,
    NoFeedback,
    RigidBodyMass,
)


def _huge(c: list[float]) -> bool:
    """Coefficients beyond 1e100 overflow the loop's double arithmetic (products, margins)."""
    return any(abs(x) > 1e100 for x in c)


class _Coefficients(_Model):
    """A transfer function ``num/den``: what both forms (s and q^-1) require of the numbers."""

    num: Coefficients
    den: Coefficients

    def problems(self, context: Context | None = None) -> Problems:
        for key in ("num", "den"):
            if _huge(getattr(self, key)):
                return [((key,), "a coefficient above 1e100 in magnitude overflows the loop")]
        if not any(self.den):
            return [(("den",), "must have a non-zero coefficient")]
        return []


class _Continuous(_Coefficients):
    def problems(self, context: Context | None = None) -> Problems:
        out = super().problems(context)
        if not out and len(_trim(self.num)) > len(_trim(self.den)):
            return [(("num",), "improper: degree of num exceeds degree of den")]
        return out

    def to_core(self) -> ContinuousTransferFunction:
        return ContinuousTransferFunction(tuple(self.num), tuple(self.den), self.discretization)


class _Discrete(_Coefficients):
    def problems(self, context: Context | None = None) -> Problems:
        out = super().problems(context)
        if not out and self.den[0] == 0.0:
            return [(("den",), "den[0] must be non-zero (causal system)")]
        return out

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

    def problems(self, context: Context | None = None) -> Problems:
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

    def problems(self, context: Context | None = None) -> Problems:
        out = super().problems(context)
        for i, change in enumerate(self.changes or []):
            here = ("changes", i)
            out += [((*here, *p), m) for p, m in change.problems(context)]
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
                out += [((*here, *p), m) for p, m in plant.problems(context)]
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

    def problems(self, context: Context | None = None) -> Problems:
        return super().problems(context) + (self._nyquist(context.sample_time) if context else [])

    def _nyquist(self, sample_time: float) -> Problems:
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

    def problems(self, context: Context | None = None) -> Problems:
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
        return super().problems(context)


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
