"""The single source of the version (pyproject reads it); a literal, because looking it up with
importlib.metadata costs 40 ms on every command."""

__version__ = "0.1.0"
