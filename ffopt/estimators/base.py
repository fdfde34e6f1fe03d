"""The estimator contract: settings that pick their compiled driver and describe themselves.

An estimator is a frozen dataclass in its own module (``ffopt/estimators/<name>.py``) holding
its settings, its per-sample step as a compiled ``inline="always"`` function beside a plain
numpy twin with the same arithmetic (filterpy style), and one *driver*: the compiled loop that
calls the shared stages of :mod:`ffopt.kernel.stages` and its own step in the order of Fig. 1.

It is known in one place, the registry :data:`ffopt.estimators.ESTIMATORS`, and everything
else asks it: the config builds its models from the registry and the settings' fields
(declared once, in the dataclass, with :func:`ffopt.fields.setting`); the store writes what
it says of itself
(:attr:`label`, :attr:`short_label`, :meth:`describe`, :attr:`recursive`,
:attr:`covariance_band`) into every result file, which is all the report reads; the theory is
found through :attr:`theory`.  Nothing outside ``ffopt/estimators/``, ``ffopt/instruments/``
and ``ffopt/config/`` compares estimator kinds.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar, Protocol, runtime_checkable

from ffopt.fields import setting as setting  # settings declared once (the config's)


@runtime_checkable
class Estimator(Protocol):
    """Settings of one estimator."""

    #: The procedure, ``none``, ``batch`` (Procedure 1) or ``online`` (Procedure 2): the
    #: config's ``estimator.mode``.
    mode: ClassVar[str]
    #: The config's ``estimator.method`` within the mode (``ls``, ``iv``), None where the mode
    #: has one estimator only.
    method: ClassVar[str | None]
    #: One line for tables and result files.
    label: ClassVar[str]
    #: Per-sample traces the driver fills (names of :class:`ffopt.kernel.layout.Traces`
    #: besides ``theta``); a run stores exactly these.
    records: ClassVar[frozenset[str]]
    #: Whether theta is estimated (then ``ubar = B(q) u`` must use past inputs only).
    estimates: ClassVar[bool]
    #: Whether theta changes within a task (recursive), not only between tasks.
    recursive: ClassVar[bool]
    #: Whether ``covariance_diagonal`` scaled by the residual variance is a covariance of theta
    #: (RLS: ``P`` is the inverse information; recursive IV's ``P`` is not even symmetric).
    covariance_band: ClassVar[bool]
    #: ``"module:function"`` of the first-order theory ``f(loop, variance) -> BiasPrediction``
    #: (:mod:`ffopt.theory`), or None where no theory applies.
    theory: ClassVar[str | None]

    @property
    def short_label(self) -> str:
        """The method in a few characters for legends and table cells: ``LS``, ``IV
        (reference)``, ``IV (delayed, d = 3)``, ``none``."""
        ...

    def describe(self) -> str:
        """The estimator and its settings in one line (the report's inputs)."""
        ...

    def driver(self) -> Callable:
        """The compiled driver: ``driver(coefficients, drive, signals, traces, tasks,
        settings, changes) -> number of diverged lanes`` (groups of
        :mod:`ffopt.kernel.layout`): a :class:`ffopt.kernel.driver.Driver`, as
        :func:`ffopt.kernel.driver.instantiate` makes it."""
        ...

    def kernel_settings(self, loop) -> tuple:
        """The driver's ``settings`` argument (a tuple or NamedTuple of numbers and arrays) for
        a prepared loop (``n_params``, ``r_shaped``, ``feedforward.basis`` are what they use)."""
        ...

    def signal_history(self, n_taps: int) -> int:
        """Past samples of the loop's signals the driver reads (``n_taps``: the basis length)."""
        ...

    def model_problems(self, spans_plant: bool) -> list[tuple[tuple, str]]:
        """(path under ``estimator``, message) for settings that cannot work with this loop:
        ``spans_plant`` says whether the basis spans every plant of the run."""
        ...

    def problems(self, basis_length: int) -> list[tuple[tuple, str]]:
        """(path under ``estimator``, message) for settings that cannot work with a basis of
        ``basis_length`` taps; checked with the rest of the experiment's consistency."""
        ...


class EstimatorDefaults:
    """What most estimators share: no driver settings, no settings that can be invalid, signals
    read only as far back as the basis is long, no theory, a description from the labels.
    Estimators inherit it and override what differs."""

    method: ClassVar[str | None] = None
    estimates: ClassVar[bool] = True
    recursive: ClassVar[bool] = False
    covariance_band: ClassVar[bool] = False
    theory: ClassVar[str | None] = None

    @property
    def short_label(self) -> str:
        return (self.method or self.mode).upper()

    def describe(self) -> str:
        return f"{self.mode} {self.short_label}"

    def procedure_settings(self) -> tuple:
        """The mode and the settings every estimator of this mode has (in
        :data:`ffopt.estimators.ESTIMATORS`): equal for estimators that differ only in their
        method (e.g. RLS and recursive IV with the same forgetting), which the report
        compares."""
        import dataclasses

        from ffopt.estimators import ESTIMATORS

        names = [{f.name for f in dataclasses.fields(c)} for c in ESTIMATORS
                 if c.mode == self.mode]  # fmt: skip
        common = set.intersection(*names) if names else set()
        return (self.mode, *((f.name, getattr(self, f.name)) for f in dataclasses.fields(self)
                             if f.name in common))  # fmt: skip

    def kernel_settings(self, loop) -> tuple:
        return ()

    def problems(self, basis_length: int) -> list[tuple[tuple, str]]:
        return []

    def signal_history(self, n_taps: int) -> int:
        return n_taps

    def model_problems(self, spans_plant: bool) -> list[tuple[tuple, str]]:
        return []


class RecursiveDefaults(EstimatorDefaults):
    """What the recursive (online) estimators share: forgetting, the prior ``P0`` and the bound
    on ``trace(P)`` (docs/theory.md §4)."""

    forgetting: float
    initial_covariance: float
    covariance_limit: float | None
    prior: str

    recursive: ClassVar[bool] = True

    def describe(self) -> str:
        return (f"{self.mode} {self.short_label}, lambda {self.forgetting}, "
                f"p0 {self.initial_covariance} ({self.prior})")  # fmt: skip

    def problems(self, basis_length: int) -> list[tuple[tuple, str]]:
        return super().problems(basis_length) + covariance_limit_problems(self)

    def covariance_bound(self, n_params: int, regressor_rms=None) -> tuple:
        """``(P0, trace limit)`` in the basis' own units.  ``prior: scaled`` (the default) is
        ``P0 = p0 diag(1 / rms_j^2)`` with ``rms_j`` the RMS of the noise-free regressor
        ``Psi_j(q) r`` (:func:`regressor_rms`; ones when not given), so that writing a basis
        function in other units changes nothing but its parameter's units; ``prior:
        identity`` is the paper's ``P0 = p0 I``.  The limit defaults to ``trace(P0)`` with
        forgetting, none without."""
        import numpy as np

        rms = np.ones(n_params) if regressor_rms is None else np.asarray(regressor_rms, float)
        scale = 1.0 / rms**2 if self.prior == "scaled" else np.ones(n_params)
        p0 = self.initial_covariance * np.diag(scale)
        limit = self.covariance_limit
        if limit is None:
            limit = np.inf if self.forgetting == 1.0 else float(np.trace(p0))
        return p0, float(limit)

    def kernel_covariance(self, loop) -> tuple:
        """``(P0, trace limit)`` in the kernel's coordinates (each regressor divided by
        ``loop.regressor_scale``, so ``P_kernel = D P D``; ``ffopt.simulation.coordinates``)."""
        import numpy as np

        sigma = getattr(loop, "regressor_scale", None)
        sigma = np.ones(loop.n_params) if sigma is None else sigma
        rms = regressor_rms(loop.r_basis) * sigma  # exact: sigma holds powers of two
        p0, limit = self.covariance_bound(loop.n_params, rms)
        p0_kernel = p0 * np.outer(sigma, sigma)
        if np.isfinite(limit):
            limit = limit * float(np.trace(p0_kernel) / np.trace(p0))
        return p0_kernel, float(limit)


def covariance_limit_problems(settings) -> list[tuple[tuple, str]]:
    """A ``covariance_limit`` given with ``forgetting = 1``, where it has no effect (every
    estimator with forgetting and a bound on ``trace(P)``)."""
    if settings.covariance_limit is not None and settings.forgetting == 1.0:
        return [(("covariance_limit",), "has no effect with forgetting = 1 (P only shrinks): "
                 "remove it or set forgetting < 1")]  # fmt: skip
    return []


def regressor_rms(r_basis):
    """RMS of each noise-free regressor ``Psi_j(q) r`` over the record (1 where it is 0)."""
    import numpy as np

    rms = np.sqrt(np.mean(np.asarray(r_basis, float) ** 2, axis=0))
    return np.where(rms > 0, rms, 1.0)
