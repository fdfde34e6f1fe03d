"""ffopt: automatic feedforward tuning experiments for motion systems.

Implements Mooren, Witvoet & Oomen, "Feedforward Motion Control: From Batch-to-Batch Learning
to Online Parameter Estimation", with the conventions fixed in ``docs/theory.md``.

The Python API (the command line is a thin layer over it; see :mod:`ffopt.api`):

* :func:`load_config` -- a YAML file, a mapping or a config, with overrides, validated
* :func:`simulate` -- one closed-loop run -> :class:`Run`
* :func:`sweep_noise`, :func:`sweep_param` -- Monte Carlo sweeps -> :class:`Sweep`
* :func:`read` -- a run or sweep file -> :class:`Run` or :class:`Sweep`
* :func:`report` -- figures and ``report.html`` of runs and sweeps
* :func:`example`, :func:`examples` -- the shipped example configs (``ffopt example``)

Array convention (used everywhere): a polynomial in the backward shift operator is a 1-D float
array ``c`` with ``c[i]`` multiplying ``x(k - i)``.  A discrete transfer function is a pair of
such arrays ``(num, den)``.  Signals are 1-D arrays indexed by sample ``k = 0 .. N-1`` with
``t = k * sample_time``; per-parameter signals are ``(N, n_a)``.

>>> import ffopt
>>> run = ffopt.simulate(ffopt.example("paper"), {"tasks": 2})   # a shipped example
>>> round(float(run.tasks.theta[-1, 0]), 6)   # the paper's m0 = 2 kg, learned in task 1
2.0
"""

from ffopt._version import __version__  # the one literal (pyproject reads it there)

#: The API, imported on first use (``import ffopt`` stays cheap for the command line).
_API = ("Model", "Run", "Signals", "Sweep", "Tasks", "example", "example_text", "examples",
        "load_config", "read", "report", "simulate", "sweep_noise", "sweep_param")  # fmt: skip
__all__ = ["__version__", *_API]


def __getattr__(name: str):
    if name in _API:
        from ffopt import api

        return getattr(api, name)
    raise AttributeError(f"module 'ffopt' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_API])
