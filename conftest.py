"""pytest's root: its folder goes on ``sys.path``, so the tests import ``tests.conftest`` and
``tests.nlms_estimator`` wherever pytest was started.  The doctests of ``ffopt/__init__.py``
and ``ffopt/api`` read the shipped examples (``ffopt.example("paper")``), not the repository's
files: they run from an installed wheel too (``tests/test_packaging.py``)."""
