"""Resource budgets: how much memory a run or a sweep needs, computed before anything is
allocated, against a limit derived from the machine (a quarter of its memory) or set with the
environment variable ``FFOPT_MEMORY_LIMIT`` (bytes, or with a suffix K, M, G, T)."""

from __future__ import annotations

import os
import re

from ffopt.errors import InputError

#: Bytes per sample of a run, beyond 8 bytes per parameter-signal: the stored signals (t, r,
#: r_shaped, u, u_ff, u_fb, y0, y_m, v, error, task), the kernel's full records of six loop
#: signals, and the in-memory HDF5 image written at the end (about twice the signals).
RUN_BYTES_PER_SAMPLE = 8 * (11 + 6) * 2
RUN_BYTES_PER_PARAMETER_SAMPLE = 8 * 4 * 2  # theta, phi, diag P, instrument


#: ``FFOPT_MEMORY_LIMIT``: a positive number of bytes, or one with a binary suffix K, M, G, T
#: (``16G``, ``512M``, ``1.5G``); nothing else.
LIMIT_PATTERN = re.compile(r"(?P<number>[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?P<unit>[KMGT]?)")
LIMIT_SCALE = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}


def memory_limit() -> tuple[int, str]:
    """The byte limit and where it comes from.

    Raises
    ------
    InputError
        ``FFOPT_MEMORY_LIMIT`` is set but is not a positive byte count (``16G``, ``512M``,
        ``1000000``): a limit that is silently ignored would let a run the user meant to cap go
        ahead.
    """
    text = os.environ.get("FFOPT_MEMORY_LIMIT")
    if text is not None and text.strip():
        match = LIMIT_PATTERN.fullmatch(text.strip().upper())
        value = float(match["number"]) * LIMIT_SCALE[match["unit"]] if match else 0.0
        if not (1 <= value < 2**63):
            raise InputError(
                f"FFOPT_MEMORY_LIMIT: {text!r} is not a memory limit; give bytes or a number "
                "with K, M, G or T (binary: 16G, 512M, 1.5G)"
            )
        return int(value), "FFOPT_MEMORY_LIMIT"
    total = _machine_memory()
    return total // 4, f"a quarter of this machine's {total / 2**30:.1f} GiB"


def _machine_memory() -> int:
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemTotal:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 8 * 2**30


def run_bytes(n_samples: float, n_params: int) -> float:
    return n_samples * (RUN_BYTES_PER_SAMPLE + n_params * RUN_BYTES_PER_PARAMETER_SAMPLE)


def sweep_bytes(n_samples: float, n_params: int, levels: int, realizations: int, n_tasks: int,
                jobs: int, lanes: int) -> float:  # fmt: skip
    """Results (estimates and RMS errors of every realization and task, twice: arrays and the
    file image) plus, per worker, a block of noise and the reference arrays."""
    results = 2 * 8.0 * levels * realizations * n_tasks * (n_params + 2)
    per_worker = 8.0 * n_samples * (lanes + 3 + 2 * n_params)
    return results + jobs * per_worker


def prepared_bytes(n_samples: float, n_params: int, points: int) -> float:
    """The prepared loops a parameter sweep holds, one per value (reference, shaped reference
    and the basis-filtered reference, each (N,) or (N, n_a), twice for the noise-free runs)."""
    return 2 * 8.0 * points * n_samples * (3 + n_params)


def gib(value: float) -> str:
    return f"{value / 2**30:.3g} GiB"
