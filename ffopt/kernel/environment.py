"""The compiler's environment, checked before numba compiles or caches anything.

Three things outside ffopt decide whether the compiled kernel can run at all, and each failed
with numba's own message (or a traceback) before:

* ``NUMBA_NUM_THREADS`` set to ``0`` or a negative number makes ``import numba`` raise;
* an installation whose ``__pycache__`` folders cannot be written, with a HOME whose cache
  cannot be either, makes every ``@njit(cache=True)`` raise "cannot cache function";
* a working folder that was deleted makes numba's error formatting raise "No such file or
  directory" during the first compile.

:func:`prepare_compiler` runs when :mod:`ffopt.kernel` is first imported, before any compiled
function is defined: the first is refused with the variable named, the second falls back to a
cache in the temporary folder (with a note), the third is refused with what to do.  What numba
does in every process before cached code runs is made cheaper next
(:mod:`ffopt.kernel.loading`).
"""

from __future__ import annotations

import os
import tempfile
import warnings
from pathlib import Path

from ffopt.errors import CompilerNote, InputError

PACKAGE = Path(__file__).resolve().parents[1]


def check_thread_count() -> None:
    """``NUMBA_NUM_THREADS``, when set, must be a positive integer (numba refuses 0)."""
    text = os.environ.get("NUMBA_NUM_THREADS")
    if text is None or not text.strip():
        return
    try:
        count = int(text)
    except ValueError:
        count = 0
    if count < 1:
        raise InputError(
            f"NUMBA_NUM_THREADS: {text!r} is not a thread count; give 1 or more, or unset it"
        )


def check_working_folder() -> None:
    """The working folder must exist (numba and relative output names need it)."""
    try:
        os.getcwd()
    except FileNotFoundError:
        raise InputError(
            "the working folder no longer exists (it was deleted or moved); "
            "change to an existing folder"
        ) from None


def _probe() -> None:
    """A function whose code object the cache locators can be asked about."""


def numba_cache_locator(source: Path):
    """The cache locator numba picks for functions defined in ``source``: the first of its
    locator classes, in its own order, that can cache there (the in-tree ``__pycache__``,
    ``NUMBA_CACHE_DIR``, the user-wide cache under HOME, ...), or None where none can.

    Raises LookupError where this cannot be known: a numba that keeps its locators elsewhere,
    or locators the user chose (``NUMBA_CACHE_LOCATOR_CLASSES``)."""
    from numba.core import caching, config

    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl", None)
    locators = getattr(impl, "_locator_classes", None)
    if not locators or getattr(config, "CACHE_LOCATOR_CLASSES", None):
        raise LookupError("numba's cache locators are not the known ones")
    for locator in locators:
        try:
            found = locator.from_function(_probe, str(source))
        except Exception:  # a locator that fails is one that cannot be used
            continue
        if found is not None:
            return found
    return None


def _numba_can_cache(source: Path) -> bool:
    """Whether numba finds a writable cache for ``source`` by itself: numba's own locators
    decide (trusted where they cannot be asked)."""
    try:
        return numba_cache_locator(source) is not None
    except LookupError:
        return True


def temporary_cache() -> Path:
    """The fallback cache folder: one per user in the temporary folder."""
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    return Path(tempfile.gettempdir()) / f"ffopt-numba-cache-{uid}"


def ensure_cache_location() -> None:
    """Point numba at a temporary cache when neither the installation nor HOME can hold one."""
    import numba

    if os.environ.get("NUMBA_CACHE_DIR") or numba.config.CACHE_DIR:
        return
    if _numba_can_cache(PACKAGE / "kernel" / "stages.py"):
        return
    folder = temporary_cache()
    try:
        folder.mkdir(mode=0o700, exist_ok=True)
    except OSError:
        return  # nothing writable at all: numba says so itself
    numba.config.CACHE_DIR = str(folder)
    warnings.warn(
        f"the installation and HOME cannot hold numba's compiled cache; using {folder} "
        "(set NUMBA_CACHE_DIR to choose)",
        CompilerNote,
        stacklevel=2,
    )


def prepare_compiler() -> None:
    """All three checks, in the order numba would meet them."""
    check_thread_count()
    check_working_folder()
    ensure_cache_location()
