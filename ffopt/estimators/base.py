"""The estimator contract: settings that pick their compiled driver.

An estimator is a frozen dataclass in its own module (``ffopt/estimators/<name>.py``) holding
its settings, its per-sample step as a compiled ``inline="always"`` function beside a plain
numpy twin with the same arithmetic (filterpy style), and one *driver*: the compiled loop that
calls the shared stages of :mod:`ffopt.kernel.stages` and its own step in the order of Fig. 1.
Nothing else in ffopt compares estimator kinds: results, store, theory and report ask the
estimator (``mode``, ``method``, ``records``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable


@runtime_checkable
class Estimator(Protocol):
    """Settings of one estimator."""

    #: ``none``, ``batch`` (Procedure 1) or ``online`` (Procedure 2), as in the config.
    mode: str
    #: ``ls`` or ``iv``.
    method: str
    #: One line for tables and result files.
    label: str
    #: Per-sample traces the driver fills (names of :class:`ffopt.kernel.layout.Traces`
    #: besides ``theta``); a run stores exactly these.
    records: frozenset[str]

    @property
    def estimates(self) -> bool:
        """Whether theta is estimated (then ``ubar = B(q) u`` must use past inputs only)."""
        ...

    def driver(self) -> Callable:
        """The compiled driver: ``driver(coefficients, drive, signals, traces, tasks,
        settings) -> number of diverged lanes`` (groups of :mod:`ffopt.kernel.layout`)."""
        ...

    def kernel_settings(self, loop) -> tuple:
        """The driver's ``settings`` argument (a tuple or NamedTuple of numbers and arrays) for
        a prepared loop (``n_params``, ``r_shaped``, ``feedforward.basis`` are what they use)."""
        ...

    def signal_history(self, n_taps: int) -> int:
        """Past samples of the loop's signals the driver reads (``n_taps``: the basis length)."""
        ...

    def problems(self, basis_length: int) -> list[tuple[tuple, str]]:
        """(path under ``estimator``, message) for settings that cannot work with a basis of
        ``basis_length`` taps; checked with the rest of the experiment's consistency."""
        ...


class EstimatorDefaults:
    """What most estimators share: no driver settings, no settings that can be invalid, and
    signals read only as far back as the basis is long.  Estimators inherit it and override
    what differs."""

    def kernel_settings(self, loop) -> tuple:
        return ()

    def problems(self, basis_length: int) -> list[tuple[tuple, str]]:
        return []

    def signal_history(self, n_taps: int) -> int:
        return n_taps
