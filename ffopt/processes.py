"""Child processes that must not outlive the process that made them."""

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
