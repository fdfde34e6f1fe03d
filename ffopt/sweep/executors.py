"""Where shards run: local processes (crash-tolerant) or a dask.distributed cluster.

Both call ``on_result(result)`` in the calling process as shards finish, in any order; the
caller commits each result atomically, so a killed sweep loses only the work in flight.
"""

from __future__ import annotations

import contextlib
import itertools
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from ffopt.errors import RunFailure
from ffopt.processes import kill_when_parent_dies

#: Times a shard is resubmitted after its worker died before the sweep gives up.
MAX_RETRIES = 3
#: Seconds to wait for a dask scheduler before giving up.
CONNECT_TIMEOUT = 10


def _die_with_parent(parent: int) -> None:
    """Worker initializer: exit when the sweep's process dies (SIGKILL included), so that no
    worker is left blocked forever.  Linux: the kernel sends SIGKILL on the parent's death
    (PR_SET_PDEATHSIG); elsewhere a thread polls the parent pid once a second."""
    kill_when_parent_dies(parent)
    # Ctrl-C reaches the whole process group: the sweep's process handles it (exit 130,
    # committed shards kept) and stops the pool; a worker dying of it would look like a crash
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while True:
            time.sleep(1.0)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


#: Shards submitted to the pool per worker at any time, one more as each finishes: enough
#: that no worker waits for its next shard (the pool queues one per worker and one more
#: ahead), few enough that waiting for the next finished shard stays cheap
#: (``concurrent.futures.wait`` visits every future it is given: with all of a 4000-shard
#: sweep submitted at once, 1.9 ms a call, quadratic in the shards).
IN_FLIGHT_PER_WORKER = 4

#: Seconds a terminated worker is given to exit before it is killed.
STOP_GRACE = 1.0


def _stop(pool: ProcessPoolExecutor) -> None:
    """Cancel the queued shards and end the workers now, the ones in a long shard included:
    leaving the pool's block otherwise waits for every queued shard (the rest of the sweep),
    and interpreter exit for the shards in flight, before Ctrl-C or a failed commit is
    reported.  Only the shards in flight are lost; committed ones are kept.

    The workers are taken before ``shutdown``, which forgets them; each gets SIGTERM, then
    SIGKILL after :data:`STOP_GRACE` seconds.  A second Ctrl-C meanwhile is ignored, so the
    stop itself is never cut short.
    """
    workers = list((getattr(pool, "_processes", None) or {}).values())
    with _ignoring_interrupts():
        pool.shutdown(wait=False, cancel_futures=True)
        for process in workers:  # the executor has no public way to end its workers
            if process.is_alive():
                process.terminate()
        deadline = time.monotonic() + STOP_GRACE
        for process in workers:
            process.join(max(0.0, deadline - time.monotonic()))
            if process.is_alive():
                process.kill()
                process.join(STOP_GRACE)


@contextlib.contextmanager
def _ignoring_interrupts():
    """SIGINT ignored inside the block (main thread only; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def run_local(
    fn: Callable,
    shared,
    specs: Sequence,
    jobs: int,
    on_result: Callable,
    on_retry: Callable[[object, int], None] | None = None,
    alongside: Callable[[], None] | None = None,
) -> None:
    """Run ``fn(shared, spec)`` for every spec on ``jobs`` processes, and ``alongside()`` (work
    of this process that does not need the shards, e.g. the theory) while they run.

    A worker that dies (segfault, OOM kill, SIGKILL) breaks a ProcessPoolExecutor; the pool is
    then rebuilt and every unfinished shard resubmitted, up to :data:`MAX_RETRIES` times each
    that it was in the pool when it broke.  At most :data:`IN_FLIGHT_PER_WORKER` shards per
    worker are in the pool at a time.
    ``multiprocessing.Pool`` would hang instead (docs/theory.md §6).  ``jobs == 1`` runs in this
    process, ``alongside`` after the shards.
    """
    side = _Alongside(alongside)
    if jobs == 1:
        for spec in specs:
            on_result(fn(shared, spec))
        side.finish()
        return
    pending = dict.fromkeys(specs)  # the shards not yet finished, in order
    attempts = {spec: 0 for spec in specs}
    context = multiprocessing.get_context("fork")
    while pending:
        with ProcessPoolExecutor(max_workers=jobs, mp_context=context,
                                 initializer=_die_with_parent,
                                 initargs=(os.getpid(),)) as pool:  # fmt: skip
            queued = iter(list(pending))
            futures: dict = {}  # future -> spec, of the shards in the pool
            submitted: set = set()  # of this pool: what a broken pool may have lost
            broken = not _submit(pool, fn, shared, queued, futures, submitted,
                                 IN_FLIGHT_PER_WORKER * jobs)  # fmt: skip
            side.start()  # the workers are forked (all at the first submit): no fork after it
            try:
                while futures:
                    done, _ = wait(futures, return_when=FIRST_COMPLETED)
                    for future in done:
                        spec = futures.pop(future)
                        try:
                            result = future.result()
                        except BrokenProcessPool:
                            broken = True
                            continue
                        del pending[spec]
                        on_result(result)
                        if not broken:
                            broken = not _submit(pool, fn, shared, queued, futures, submitted)
                    if broken:
                        break
            except BaseException:  # Ctrl-C, or a commit that failed: stop at once
                _stop(pool)
                raise
        if broken:
            side.finish()  # the pool is forked again: no thread of ours may run then
            for spec in [spec for spec in pending if spec in submitted]:  # the lost ones
                attempts[spec] += 1
                if attempts[spec] > MAX_RETRIES:
                    raise RunFailure(
                        f"a worker died {MAX_RETRIES + 1} times while running shard {spec.name}; "
                        "giving up (completed shards are kept, rerun to resume)"
                    )
                if on_retry is not None:
                    on_retry(spec, attempts[spec])
    side.finish()


def _submit(pool, fn, shared, queued, futures: dict, submitted: set, count: int = 1) -> bool:
    """Submit the next ``count`` specs of the iterator ``queued`` (fewer where it ends);
    False where the pool has broken meanwhile (a worker died after the shard just finished:
    the spec taken stays unfinished and unsubmitted, for the next pool)."""
    for spec in itertools.islice(queued, count):
        try:
            futures[pool.submit(fn, shared, spec)] = spec
        except BrokenProcessPool:
            return False
        submitted.add(spec)
    return True


class _Alongside:
    """``fn()`` in a thread of this process while the workers run, or inline at
    :meth:`finish` if never started; :meth:`finish` waits for it and raises what it raised.

    The thread starts only once a pool's workers are forked, and is waited for before a pool is
    forked again: a process forked while another thread runs can inherit a held lock."""

    def __init__(self, fn: Callable[[], None] | None) -> None:
        self.fn = fn
        self.thread: threading.Thread | None = None
        self.error: BaseException | None = None

    def start(self) -> None:
        if self.fn is None or self.thread is not None:
            return

        def work() -> None:
            try:
                self.fn()
            except BaseException as exc:  # re-raised in the calling thread by finish()
                self.error = exc

        self.thread = threading.Thread(target=work, name="ffopt-alongside", daemon=True)
        self.thread.start()

    def finish(self) -> None:
        if self.fn is None:
            return
        if self.thread is None:
            self.fn()
        else:
            self.thread.join()
        self.fn = None
        if self.error is not None:
            raise self.error


def _connect(client_type, address, error):
    """A dask Client for ``address``, or ``error`` after :data:`CONNECT_TIMEOUT` seconds.

    The connection is made in a helper thread and waited for here: a server that accepts TCP
    but never speaks dask would hold ``Client()`` in its handshake for ever, whatever its own
    timeout says.
    """
    box: dict = {}

    def connect() -> None:
        try:
            box["client"] = client_type(address, timeout=CONNECT_TIMEOUT)
        except Exception as exc:  # reported below, in the calling thread
            box["error"] = exc

    thread = threading.Thread(target=connect, daemon=True)
    thread.start()
    thread.join(CONNECT_TIMEOUT + 1)
    if "client" in box:
        return box["client"]
    reason = box["error"].__class__.__name__ if "error" in box else "no answer"
    raise error(
        f"--scheduler {address}: no dask scheduler answered within {CONNECT_TIMEOUT} s "
        f"({reason}); committed shards are kept, run again to resume"
    )


def run_dask(
    fn: Callable,
    shared,
    specs: Sequence,
    scheduler: str | object,
    on_result: Callable,
) -> None:
    """Run the shards on a dask.distributed cluster (``pip install ffopt[dask]``).

    ``scheduler`` is an address (``tcp://host:8786``) or an existing ``Client``.  Dask retries
    tasks whose worker died (``retries=MAX_RETRIES``).
    """
    try:
        from distributed import Client, as_completed
    except ImportError:
        from ffopt.errors import InputError

        raise InputError(
            "--executor dask needs dask.distributed: pip install 'ffopt[dask]'"
        ) from None
    from ffopt.errors import InputError

    own = not isinstance(scheduler, Client)
    client = _connect(Client, scheduler, InputError) if own else scheduler
    try:
        remote = client.scatter([shared], broadcast=True)[0]  # one object, even a tuple
        futures = [
            client.submit(fn, remote, spec, pure=False, retries=MAX_RETRIES) for spec in specs
        ]
        for future in as_completed(futures):
            on_result(future.result())
    except (OSError, TimeoutError) as exc:
        raise RunFailure(
            f"the dask cluster was lost ({exc.__class__.__name__}); committed shards are kept, "
            "run again to resume"
        ) from None
    finally:
        if own:
            client.close()
