"""What every config model shares: the base model (unknown keys refused, frozen), the
cross-field :class:`Context`, the problems' form and the common number types."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

Problems = list[tuple[tuple, str]]


@dataclass(frozen=True)
class Context:
    """What a part's cross-field checks may need of the rest of the config: one object, passed
    to every ``problems(context)`` (e.g. a flexible mode must lie below the Nyquist frequency
    of the sample time)."""

    sample_time: float
    tasks: int


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    def problems(self, context: Context | None = None) -> Problems:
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
