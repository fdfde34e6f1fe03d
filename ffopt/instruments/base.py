"""The instrument contract."""

from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from ffopt.fields import setting as setting  # settings declared once (the config's)


class KernelInstrument(NamedTuple):
    """An instrument as the kernel uses it: ``z(k) = deterministic[k] + phi(k - delay)``."""

    deterministic: np.ndarray  # (N, n_a); zeros when the instrument has no deterministic part
    delay: int  # >= 0: add the regressor ``delay`` samples back; -1: no such part


@runtime_checkable
class Instrument(Protocol):
    """Settings of one instrument (a frozen dataclass)."""

    #: The config's ``instrument.kind``.
    kind: str
    #: How far back, beyond the basis length, the instrument reads the measured output.
    lookback: int

    def describe(self) -> str:
        """A few words for labels: ``reference``, ``delayed, d = 3``."""
        ...

    def problems(self, basis_length: int) -> list[tuple[tuple, str]]:
        """(path under ``estimator.instrument``, message) for settings that make it invalid."""
        ...

    def model_problems(self, spans_plant: bool) -> list[tuple[tuple, str]]:
        """As :meth:`problems`, for what depends on the loop: whether the basis spans every
        plant of the run (theta0 exists)."""
        ...

    def for_kernel(self, r_shaped: np.ndarray, basis: np.ndarray) -> KernelInstrument:
        """The kernel's form, given ``C_r r`` (N,) and the (n_a, L) basis matrix."""
        ...
