"""ffopt: automatic feedforward tuning experiments for motion systems.

Implements Mooren, Witvoet & Oomen, "Feedforward Motion Control: From Batch-to-Batch Learning
to Online Parameter Estimation", with the conventions fixed in the project's design notes.

Array convention (used everywhere): a polynomial in the backward shift operator is a 1-D float
array ``c`` with ``c[i]`` multiplying ``x(k - i)``.  A discrete transfer function is a pair of
such arrays ``(num, den)``.  Signals are 1-D arrays indexed by sample ``k = 0 .. N-1`` with
``t = k * sample_time``; per-parameter signals are ``(N, n_a)``.
"""

#: The single source of the version (pyproject reads it); a literal, because looking it up with
#: importlib.metadata costs 40 ms on every command.
__version__ = "0.1.0"
