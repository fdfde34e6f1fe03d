"""The config's reference model (``reference``): fourth-order point-to-point moves, a union on
``kind``."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, StrictBool

from ffopt.config.base import Context, FiniteFloat, PositiveFloat, Problems, _Model
from ffopt.reference import Limits, Move, PointToPointSequence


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

    def problems(self, context: Context | None = None) -> Problems:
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
