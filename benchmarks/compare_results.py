"""Compare the HDF5 result files of two folders dataset by dataset, bit for bit.

Used to show that a refactor changed no result: ``make paper`` before and after, then
``python benchmarks/compare_results.py OLD_DIR NEW_DIR [--ignore ATTR ...]``.  Prints every
dataset or attribute that differs (attributes that name versions are ignored, and those given
with ``--ignore``, e.g. ``config`` when only the config's spelling changed) and exits 1 if any
does.  Items only in the new files (datasets or attributes added) are listed and counted apart;
``--strict`` counts them as differences.  Subfolders are compared too.  For numbers that
differ, the largest difference is printed relative to the dataset's largest magnitude
(``max |new - old| / max |old|``), so a change in the last digits reads as such.
"""

from __future__ import annotations

import sys
from pathlib import Path

import h5py
import numpy as np

IGNORED_ATTRS = {"ffopt_version", "numpy_version"}


def items(path: Path, ignored: set[str]) -> dict[str, object]:
    out: dict[str, object] = {}
    with h5py.File(path, "r") as f:

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                out[name] = obj[()]
            for key, value in obj.attrs.items():
                if key not in IGNORED_ATTRS | ignored:
                    out[f"{name}@{key}"] = value

        visit("/", f)
        f.visititems(visit)
    return out


def same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or a.dtype != b.dtype:
        return False
    if a.dtype.kind == "f":
        return a.tobytes() == b.tobytes()
    return bool(np.all(a == b))


def size_of_change(a, b) -> str:
    """`` (relative 1.2e-15)``: the change against the old dataset's largest magnitude."""
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or a.dtype.kind not in "fi" or b.dtype.kind not in "fi":
        return ""
    a, b = a.astype(float), b.astype(float)
    finite = np.isfinite(a) & np.isfinite(b)
    if not np.array_equal(np.isfinite(a), np.isfinite(b)):
        return " (finite in one, not the other)"
    scale = np.max(np.abs(a[finite])) if finite.any() else 0.0
    change = np.max(np.abs(a[finite] - b[finite])) if finite.any() else 0.0
    return f" (relative {change / scale:.2g})" if scale > 0 else f" (absolute {change:.2g})"


def main() -> int:
    old_dir, new_dir = Path(sys.argv[1]), Path(sys.argv[2])
    rest = sys.argv[3:]
    ignored = {rest[i + 1] for i in range(len(rest) - 1) if rest[i] == "--ignore"}
    strict = "--strict" in rest
    differences = added = 0
    for old in sorted(old_dir.rglob("*.h5")):
        name = old.relative_to(old_dir)
        new = new_dir / name
        a, b = items(old, ignored), items(new, ignored)
        for key in sorted(set(a) | set(b)):
            if key not in b:
                print(f"{name}: {key} only in old")
                differences += 1
            elif key not in a:
                print(f"{name}: {key} only in new")
                added += 1
            elif not same(a[key], b[key]):
                print(f"{name}: {key} differs{size_of_change(a[key], b[key])}")
                differences += 1
        print(f"{name}: {len(a)} items compared")
    if strict:
        differences += added
    verdict = "bit-identical" if not differences else f"{differences} differences"
    print(verdict + (f" (every old item; {added} items added)" if added and not strict else ""))
    return 1 if differences else 0


if __name__ == "__main__":
    sys.exit(main())
