"""ffopt's compiled sources and their one digest: what numba's cached machine code of ffopt
depends on besides numba itself and the CPU (:mod:`ffopt.kernel.cache` drops stale caches by
it, :mod:`ffopt.kernel.shipped` ships code keyed by it)."""

from __future__ import annotations

import hashlib
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1]


def compiled_sources() -> list[Path]:
    """Every ffopt module that compiles code with numba, and the result schema (it names the
    kernel's trace arrays), in a fixed order."""
    return sorted(
        p
        for p in PACKAGE.rglob("*.py")
        if "numba" in p.read_text(errors="replace") or p == PACKAGE / "schema.py"
    )


def sources_digest() -> str:
    """SHA-256 over the relative paths and contents of :func:`compiled_sources`."""
    digest = hashlib.sha256()
    for path in compiled_sources():
        digest.update(str(path.relative_to(PACKAGE)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()
