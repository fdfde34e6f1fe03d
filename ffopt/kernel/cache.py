"""A cache key over all of ffopt's compiled sources.

Numba's on-disk cache of a function is keyed on the source file that defines it, not on the
files of the functions it calls (inlined stages, dense solves, noise streams).  An edit of
``ffopt/kernel/stages.py`` would otherwise leave the drivers in ``ffopt/estimators/`` loading
machine code compiled from the old stages.  Here one digest covers every ffopt module that
uses numba; when it differs from the digest stored beside the caches, all ffopt cache files
(``*.nbi``, ``*.nbc``, with the symbols files of :mod:`ffopt.kernel.loading`) are removed
before anything is loaded, and the new digest is stored.
Called once per process (:func:`ensure_fresh`), before the first compiled driver runs (about
1 ms).
"""

from __future__ import annotations

import functools
import os

from ffopt.kernel.loading import SYMBOLS_PREFIX
from ffopt.kernel.shipped import seed_numba_cache
from ffopt.kernel.sources import PACKAGE, sources_digest

STAMP = PACKAGE / "__pycache__" / "compiled-sources.sha256"


def refresh_compiled_cache(digest: str) -> bool:
    """Drop ffopt's numba caches if the compiled sources' ``digest`` differs from the stored
    one; True when it did.

    Best effort: an unwritable installation keeps numba's own per-file check.
    """
    try:
        if STAMP.exists() and STAMP.read_text() == digest:
            return False
        for pattern in ("*.nb[ic]", f"{SYMBOLS_PREFIX}*"):  # the symbols of the code removed
            for cached in PACKAGE.rglob(f"__pycache__/{pattern}"):
                cached.unlink(missing_ok=True)
        STAMP.parent.mkdir(exist_ok=True)
        tmp = STAMP.with_name(f"{STAMP.name}.{os.getpid()}.tmp")
        tmp.write_text(digest)
        os.replace(tmp, STAMP)
        return True
    except OSError:
        return False


@functools.cache
def ensure_fresh() -> bool:
    """:func:`refresh_compiled_cache`, then the machine code shipped in a wheel copied into
    numba's cache where it applies (:func:`ffopt.kernel.shipped.seed_numba_cache`); once per
    process."""
    digest = sources_digest()
    refreshed = refresh_compiled_cache(digest)
    seed_numba_cache(digest)
    return refreshed
