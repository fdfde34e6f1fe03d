"""No estimation: the feedforward keeps ``theta_init`` for the whole run."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from ffopt.estimators.base import EstimatorDefaults
from ffopt.kernel.driver import (
    instantiate,
    no_close,
    no_estimate,
    no_occasional,
    no_record,
    no_work,
)
from ffopt.kernel.fused import LaneStep, no_lines


@dataclass(frozen=True)
class NoEstimator(EstimatorDefaults):
    """A fixed feedforward: theta stays at theta_init."""

    mode: ClassVar[str] = "none"
    label: ClassVar[str] = "none (fixed feedforward)"
    records: ClassVar[frozenset[str]] = frozenset()
    estimates: ClassVar[bool] = False

    @property
    def short_label(self) -> str:
        return "none"

    def describe(self) -> str:
        return "none (fixed feedforward)"

    def driver(self):
        return drive_fixed


#: The loop with a fixed feedforward: stages 1, 2, 4, 5 of Fig. 1, no estimator.
drive_fixed = instantiate("drive_fixed", globals(), start=no_work, estimate=no_estimate,
                          occasional=no_occasional, record=no_record, close=no_close,
                          lane_step=LaneStep(no_lines, no_lines, no_lines, no_lines))  # fmt: skip
