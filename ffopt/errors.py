"""The one domain exception family, translated to exit statuses by the CLI.

Exit statuses (documented in the README):

* 2 -- bad input: invalid config, bad command-line value, refused overwrite, wrong file kind.
* 1 -- a run that fails: unstable closed loop, diverging simulation.
"""

from __future__ import annotations


class FfoptError(Exception):
    """Base class: a message meant for the user and the exit status it maps to."""

    exit_code = 1

    def __init__(self, message: str, *, lines: list[str] | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.lines = lines if lines is not None else [message]

    def __str__(self) -> str:
        """Every problem, one per line (``message`` is the first)."""
        return "\n".join(self.lines)


class InputError(FfoptError):
    """Bad input (config, option, file): exit status 2."""

    exit_code = 2


class RunFailure(FfoptError):
    """A run that fails (unstable loop, divergence): exit status 1."""

    exit_code = 1


class OutputBusy(InputError):
    """The output is being written by another ffopt process (exit status 2): a writer that
    picked a default name takes the next one instead."""


class ConditioningWarning(UserWarning):
    """A result that double precision cannot give to many digits (an ill-conditioned shaper or
    normal matrix): the CLI prints it as a note, the API as a warning."""


class CompilerNote(UserWarning):
    """Something about the compiler's set-up the user should know (a fallback cache folder):
    the CLI prints it as a note."""
