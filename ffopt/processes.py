"""Child processes: how many to start, and that they must not outlive the process that made
them."""

from __future__ import annotations

import os
import signal
import sys


def kill_when_parent_dies(parent: int) -> None:
    """In a child of process ``parent``: have the kernel SIGKILL this process when its parent
    dies (Linux: PR_SET_PDEATHSIG; elsewhere nothing is asked), and exit now if the parent
    already died before the request took effect."""
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGKILL))
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:
        os._exit(1)


def usable_cores() -> int:
    """The cores this process may run on: its CPU affinity (``taskset``, a container's
    cpuset) where the platform reports it, else every core of the machine; at least 1.
    ``os.cpu_count()`` alone counts the machine's: two workers on the one core ``taskset -c
    0`` leaves would share it."""
    count = getattr(os, "process_cpu_count", None)  # Python 3.13: the affinity's count
    if count is not None:
        return max(1, count() or 1)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # no affinity on this platform
        return os.cpu_count() or 1
