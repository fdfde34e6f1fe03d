"""pytest's root: its folder goes on ``sys.path``, so the tests import ``tests.conftest`` and
``tests.nlms_estimator`` wherever pytest was started.  The doctests of ``ffopt/__init__.py``
and ``ffopt/api`` read the shipped examples (``ffopt.example("paper")``), not the repository's
files: they run from an installed wheel too (``tests/test_packaging.py``)."""


def pytest_configure(config):
    """Before any test process compiles: drop stale numba caches once, in the process that
    starts the run (with ``-n``, pytest-xdist's controller), so that two worker processes
    never clear the cache under each other (:mod:`ffopt.kernel.cache`)."""
    if not hasattr(config, "workerinput"):
        from ffopt.kernel.cache import ensure_fresh

        ensure_fresh()
