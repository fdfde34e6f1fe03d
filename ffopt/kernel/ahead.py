"""Compiling ahead, in a child process, what a run needs after its driver.

On a cold cache the first run of a config compiles its estimator's driver (5-7 s on the
development machine) and then, one after another, the functions of the Cramer-Rao bound
(the loop's impulse responses, the output-error response and its initial state: 1.5 s more).
Those do not depend on the simulation, so :func:`compile_in_child` forks a child that compiles
them into numba's on-disk cache while this process compiles the driver; this process waits
for the child before it needs them, and then loads them from the cache.  The results are those
of compiling here (the same code, loaded instead of compiled).

The child is made only where it is safe and useful: on Linux (``os.fork``), in a process with
no other thread (a thread holding a lock at the fork would leave it held in the child; pytest's
workers have such threads, so in-process tests never fork), and when one of the functions has
no cache entry at all.  It writes nothing but numba's cache files, prints nothing, dies with
its parent, and is killed if it has not finished after :data:`CHILD_TIMEOUT` seconds (this
process then compiles the functions itself).
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

from ffopt.processes import kill_when_parent_dies

#: Seconds this process waits for the child before killing it and compiling itself.
CHILD_TIMEOUT = 120.0


def _has_cache_entry(dispatcher) -> bool:
    """Whether numba's cache holds an index for ``dispatcher`` (any signature); True where it
    cannot tell (a numba whose cache object is shaped otherwise: no child then)."""
    cache_file = getattr(getattr(dispatcher, "_cache", None), "_cache_file", None)
    index = getattr(cache_file, "_index_path", None)
    return index is None or Path(index).exists()


def compile_in_child(work: Callable[[], object], dispatchers: Sequence) -> Callable[[], None]:
    """Run ``work()`` (calls that compile ``dispatchers``) in a forked child while this process
    goes on; returns ``wait()``, to be called before this process calls any of them (once
    or more).

    Nothing is forked (and ``wait`` returns at once) where the module docstring says.
    """
    from ffopt.kernel.cache import ensure_fresh

    ensure_fresh()  # stale caches are dropped before they are judged
    cold = not all(_has_cache_entry(d) for d in dispatchers)
    single = threading.active_count() == 1
    if not (cold and single and sys.platform.startswith("linux") and hasattr(os, "fork")):
        return lambda: None
    parent = os.getpid()
    pid = os.fork()
    if pid == 0:  # the child: compile into the cache, then end without any of the parent's clean-up
        try:
            kill_when_parent_dies(parent)
            quiet = os.open(os.devnull, os.O_WRONLY)
            os.dup2(quiet, 1)
            os.dup2(quiet, 2)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                work()
        finally:
            os._exit(0)

    reaped = []

    def wait() -> None:
        if reaped:
            return
        reaped.append(pid)
        deadline = time.monotonic() + CHILD_TIMEOUT
        while os.waitpid(pid, os.WNOHANG) == (0, 0):
            if time.monotonic() > deadline:  # stuck: this process compiles instead
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                return
            time.sleep(0.005)

    return wait
