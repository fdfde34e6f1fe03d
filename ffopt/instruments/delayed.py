"""The delayed-regressor instrument ``z(k) = Psi(q) y_m(k - d)`` (docs/theory.md §4).

The equation error ``-(a(q) v)(k)`` spans ``v(k) .. v(k - L + 1)`` (``L`` the basis length) and
``z(k)`` spans ``v(k - d) .. v(k - d - L + 1)`` plus older noise through the loop, so the two are
uncorrelated exactly when ``d >= L`` and the basis spans the plant.  Where it does not, the
equation error also holds ``(A - Psi theta)(q) y0``, whose noise part ``S v`` is correlated
with ``y_m(k - d)`` at every lag: the instrument is refused there (:meth:`model_problems`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ffopt.instruments.base import KernelInstrument, setting


@dataclass(frozen=True)
class DelayedRegressor:
    delay: int = setting(description="d [samples], at least the basis length", ge=1, le=10**6)

    kind: ClassVar[str] = "delayed"

    def describe(self) -> str:
        return f"delayed, d = {self.delay}"

    @property
    def lookback(self) -> int:
        return self.delay

    def problems(self, basis_length: int) -> list[tuple[tuple, str]]:
        if self.delay >= basis_length:
            return []
        last = basis_length - 1
        return [
            (
                ("delay",),
                f"must be at least {basis_length}: the equation error spans v(k) .. "
                f"v(k - {last}) (basis length {basis_length}), so z(k) = Psi(q) y_m(k - d) "
                f"shares noise with it for d < {basis_length} and the estimate stays biased; "
                f"the smallest valid delay is {basis_length}",
            )
        ]

    def model_problems(self, spans_plant: bool) -> list[tuple[tuple, str]]:
        if spans_plant:
            return []
        return [(("kind",), "delayed needs a basis that spans the plant (theta0 exists): "
                 "otherwise the equation error holds (A - Psi theta)(q) y0 terms driven by "
                 "S v, which correlate with y_m(k - d) for every d, and the estimate is biased "
                 "in proportion to the noise variance; use instrument: reference, or a basis "
                 "that spans the plant")]  # fmt: skip

    def for_kernel(self, r_shaped: np.ndarray, basis: np.ndarray) -> KernelInstrument:
        return KernelInstrument(np.zeros((r_shaped.size, basis.shape[0])), int(self.delay))
