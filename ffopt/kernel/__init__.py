"""The compiled closed loop (paper Figs. 1-2): shared stages, array groups, dense solves.

The kernel is split the way the loop is drawn: each stage of Fig. 1 is one small compiled
function in :mod:`ffopt.kernel.stages` (plant and measurement, feedback, regressors,
feedforward and error, task close), each estimator contributes its per-sample step and one
short *driver* that calls the stages in order (``ffopt/estimators/<name>.py``), and the arrays
travel in the named groups of :mod:`ffopt.kernel.layout`.  Nothing here imports the rest of
ffopt but the result schema (:mod:`ffopt.schema`, the trace names), so every estimator module
can build on it.

Numba caches each compiled entry point keyed on its own file only;
:func:`ffopt.kernel.cache.refresh_compiled_cache` drops every ffopt cache when any compiled
source changes, so a stale stage can never be loaded from the cache of a driver that calls it.
It runs before the first driver is called (:func:`ffopt.simulation.run.run_lanes`), not at
import.
"""

from ffopt.kernel.environment import prepare_compiler
from ffopt.kernel.loading import prepare_loading

prepare_compiler()  # before any compiled function is defined (see its module)
prepare_loading()
