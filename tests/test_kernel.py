"""The staged kernel: compiled steps against their plain twins, the extension point for a new
estimator, and numba's on-disk cache."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import ffopt
from ffopt.estimators import Estimator, accumulate, rls_update
from ffopt.estimators.batch_ls import batch_accumulate
from ffopt.estimators.rls import rls_step
from ffopt.simulation import prepare, simulate
from tests.conftest import PAPER, ROOT, paper_experiment
from tests.nlms_estimator import NormalisedLMS, nlms_step, nlms_update


def _lane_rls(theta, P, phi, ubar, forgetting, limit):
    """Run the compiled rls_step on R lanes given lane-major inputs."""
    n_lanes, n_a = theta.shape
    th = np.ascontiguousarray(theta.T)
    PP = np.ascontiguousarray(np.moveaxis(P, 0, -1))
    ph = np.ascontiguousarray(phi.T)
    work = [np.zeros((n_a, n_lanes)), np.zeros(n_lanes), np.zeros(n_lanes), np.zeros(n_lanes)]
    rls_step(n_lanes, th, PP, ph, np.asarray(ubar, float), np.ones(n_lanes), 1.0, forgetting,
             1.0 / forgetting, limit, *work)  # fmt: skip
    return th.T, np.moveaxis(PP, -1, 0)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_a=st.integers(1, 4),
    lanes=st.integers(1, 5),
    forgetting=st.sampled_from([1.0, 0.999, 0.95]),
    limit=st.sampled_from([np.inf, 50.0]),
)
def test_compiled_rls_step_equals_its_plain_twin(seed, n_a, lanes, forgetting, limit):
    # twin: ffopt.estimators.rls.rls_update, 200 steps on random data, every lane on its own.
    # The twin does the same operations in the same order, so the two agree bit for bit (the
    # issue asks for 1e-12; the downdate's cancellation would amplify any reordering).
    rng = np.random.default_rng(seed)
    theta = rng.standard_normal((lanes, n_a))
    P = np.stack([10.0 * np.eye(n_a)] * lanes)
    ref_theta, ref_P = theta.copy(), P.copy()
    for _ in range(200):
        phi = rng.standard_normal((lanes, n_a)) * 10.0 ** rng.integers(-2, 3, n_a)
        ubar = rng.standard_normal(lanes)
        theta, P = _lane_rls(theta, P, phi, ubar, forgetting, limit)
        for r in range(lanes):
            ref_theta[r], ref_P[r] = rls_update(ref_theta[r], ref_P[r], phi[r], ubar[r],
                                                forgetting, limit)  # fmt: skip
    np.testing.assert_array_equal(theta, ref_theta)
    np.testing.assert_array_equal(P, ref_P)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_a=st.integers(1, 4), lanes=st.integers(1, 4))
def test_compiled_batch_accumulate_equals_its_plain_twin(seed, n_a, lanes):
    # twin: ffopt.estimators.batch_ls.accumulate; same operations, so equal bit for bit
    rng = np.random.default_rng(seed)
    normal = np.zeros((n_a, n_a, lanes))
    rhs = np.zeros((n_a, lanes))
    ref = [(np.zeros((n_a, n_a)), np.zeros(n_a)) for _ in range(lanes)]
    for _ in range(50):
        phi = rng.standard_normal((n_a, lanes))
        ubar = rng.standard_normal(lanes)
        batch_accumulate(lanes, normal, rhs, phi, ubar)
        ref = [accumulate(*ref[r], phi[:, r], ubar[r]) for r in range(lanes)]
    for r in range(lanes):
        np.testing.assert_array_equal(normal[:, :, r], ref[r][0])
        np.testing.assert_array_equal(rhs[:, r], ref[r][1])


# ---------------------------------------------------------------- a new estimator, in one place
def test_the_test_estimator_step_equals_its_plain_twin():
    rng = np.random.default_rng(7)
    theta, phi, ubar = rng.standard_normal((3, 5)), rng.standard_normal((3, 5)), rng.normal(size=5)
    expected = [nlms_update(theta[:, r], phi[:, r], ubar[r], 0.3) for r in range(5)]
    nlms_step(5, theta, phi, ubar, 0.3)
    np.testing.assert_array_equal(theta, np.stack(expected, axis=1))  # same operations, order


def test_a_new_estimator_is_one_module_from_yaml_to_the_report(tmp_path):
    """tests/nlms_estimator.py is the whole estimator: registered, the config takes
    ``method: nlms`` and its ``step_size`` (bounds from the dataclass), the run records what it
    says, the store writes it, the report describes it: nothing else in ffopt changed."""
    import ffopt
    from ffopt.errors import InputError
    from ffopt.estimators import registered

    base = {"tasks": 3, "estimator": {"mode": "online", "method": "nlms", "step_size": 0.5}}
    with pytest.raises(InputError, match="Input should be 'ls', 'iv' or 'oe'"):
        ffopt.load_config(ROOT / "configs/paper.yaml", base)  # not registered: unknown
    with registered(NormalisedLMS):
        with pytest.raises(InputError, match=r"estimator\.step_size: Input should be less than 2"):
            ffopt.load_config(ROOT / "configs/paper.yaml",
                              {"estimator": {"mode": "online", "method": "nlms",
                                             "step_size": 3}})  # fmt: skip
        with pytest.raises(InputError, match=r"estimator\.step_size: is only used with method"):
            ffopt.load_config(ROOT / "configs/paper.yaml", {"estimator.step_size": 0.1})
        run = ffopt.simulate(ROOT / "configs/paper.yaml", base, out=tmp_path / "nlms.h5")
        assert isinstance(run.loop.experiment.estimator, Estimator)
        # noise-free NLMS on the paper case converges to theta0 = m = 2 (eq. 37) ...
        np.testing.assert_allclose(run.tasks.theta[-1], [2.0], rtol=1e-9)
        # ... and the positioning error shrinks once it has
        assert run.tasks.rms_error[-1] < 1e-3 * run.tasks.rms_error[0]
        # the run stores what the estimator records, nothing more
        assert run.signals.phi is not None and run.signals.covariance_diagonal is None
        # its regressor is Psi(q) y_m, built here from y_m independently of the kernel
        y_m, basis = run.signals.y_m, run.model.basis[0]
        phi = np.convolve(y_m, basis)[: y_m.size]
        np.testing.assert_allclose(run.signals.phi[:, 0], phi, rtol=1e-12,
                                   atol=1e-12 * np.abs(phi).max())  # fmt: skip
        assert "step_size: 0.5" in run.config_yaml and run.method_label == "NLMS"
        result = ffopt.report(ffopt.read(tmp_path / "nlms.h5"), tmp_path / "report")
    text = result.html.read_text()
    assert "online NLMS" in text and "online NLMS, step 0.5" in text
    # the registration ended with the block: the config no longer knows it
    with pytest.raises(InputError, match="Input should be 'ls', 'iv' or 'oe'"):
        ffopt.load_config(ROOT / "configs/paper.yaml", base)


def test_a_new_estimator_runs_through_the_core_directly(tmp_path):
    from dataclasses import replace

    from ffopt import store

    loop = prepare(replace(paper_experiment("tasks=3"), estimator=NormalisedLMS()))
    res = simulate(loop)
    np.testing.assert_allclose(res.tasks.theta[-1], [2.0], rtol=1e-9)
    store.write_run(tmp_path / "nlms.h5", res, "name: nlms\n")
    groups = store.read_groups(tmp_path / "nlms.h5")
    assert {"phi", "ubar"} <= set(groups["signals"])
    assert "covariance_diagonal" not in groups["signals"]
    assert groups["attrs"]["method_label"] == "NLMS" and groups["attrs"]["recursive"]


# ---------------------------------------------------------------- numba's on-disk cache
def test_a_second_process_loads_every_driver_from_the_cache():
    script = textwrap.dedent(
        """
        import json
        from ffopt.simulation import prepare, simulate
        from tests.conftest import paper_experiment
        out = {}
        for mode in ("none", "batch", "online"):
            loop = prepare(paper_experiment("tasks=1", f"estimator={{mode: {mode}}}"))
            simulate(loop)
            out[mode] = list(loop.experiment.estimator.driver().cache_counts)
        print(json.dumps(out))
        """
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    run = [sys.executable, "-c", script]
    subprocess.run(run, check=True, cwd=ROOT, env=env, capture_output=True)  # fill the cache
    second = subprocess.run(run, check=True, cwd=ROOT, env=env, capture_output=True, text=True)
    import json

    stats = json.loads(second.stdout)
    for mode, (hits, misses) in stats.items():
        assert misses == 0 and hits >= 1, (mode, hits, misses)


def test_a_run_compiles_only_the_forms_and_steps_it_needs(tmp_path):
    """A cold paper run (online RLS, no initial window, fixed 2-state plant and controller)
    compiles exactly one driver, the rigid-body and two-state forms of stage 1, four
    allocations, and none of the initial window's solves; the wafer stage (6 + 6 states)
    takes the row-by-row forms, a changing plant the switching one.  (numba's compile events
    in a fresh process with an empty cache.)"""
    from ffopt.config import build_experiment, load_config
    from ffopt.kernel.plant import stage_forms
    from ffopt.simulation.run import kernel_inputs

    script = textwrap.dedent(
        """
        import json
        from numba.core import event
        listener = event.RecordingListener()
        event.register("numba:compile", listener)
        import ffopt
        run = ffopt.simulate("configs/paper.yaml")
        names = {ev.data["dispatcher"].py_func.__qualname__ for _, ev in listener.buffer}
        empties = sum(ev.is_start and "np_empty" in ev.data["dispatcher"].py_func.__qualname__
                      for _, ev in listener.buffer)
        print(json.dumps([sorted(names), run.tasks.crb_std.tolist(), empties]))
        """
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NUMBA_CACHE_DIR": str(tmp_path)}
    done = subprocess.run([sys.executable, "-c", script], check=True, cwd=ROOT, env=env,
                          capture_output=True, text=True)  # fmt: skip
    import json

    names, crb_std, empties = json.loads(done.stdout.splitlines()[-1])
    compiled = set(names)
    assert {name for name in compiled if name.startswith("drive")} == {"drive_rls_two_rigid"}
    # the bound's functions were compiled by a child meanwhile (ffopt.kernel.ahead) and loaded
    # here from the cache; the bound is the one this process computes by itself
    assert not compiled & {"oe_response", "initial_differences", "delta_response"}, compiled
    assert crb_std == ffopt.simulate(PAPER).tasks.crb_std.tolist()
    assert not compiled & {"initial_window_step", "initial_window_step_iv", "solve_general",
                           "solve_normal_equations", "raise_with_shape_context"}  # fmt: skip
    assert not any("shape_context" in name for name in compiled)  # no slice assignment
    # the state is made by np.zeros (1-3 dimensions) and np.full(n, float) only: each other
    # signature of np.empty (np.zeros and np.full call it) is 0.07 s more of a first run
    assert empties <= 4, empties
    wafer = prepare(build_experiment(load_config(ROOT / "configs/wafer_stage.yaml")))
    inputs = kernel_inputs(wafer)
    assert stage_forms(inputs.coefficients, inputs.loop.plant_state_space.delta,
                       inputs.changes) == ("rows", "rows")  # fmt: skip
    varying = prepare(build_experiment(load_config(ROOT / "configs/paper_mass_change.yaml")))
    inputs = kernel_inputs(varying)
    assert stage_forms(inputs.coefficients, inputs.loop.plant_state_space.delta,
                       inputs.changes) == ("two", "switching")  # fmt: skip


_CACHED_RUN = """
import json, sys
import numba as nb
import numpy as np
from numba.core import caching
from numba.core.runtime import nrtdynmod
from numba.core.typing import typeof
from numba.core import codegen
import inspect
numbas_unserialize = inspect.getattr_static(codegen.JITCodeLibrary, "_unserialize")
numbas_loader = caching.Cache.load_overload
numbas_runtime = nrtdynmod.compile_nrt_functions
numbas_typeof = typeof.typeof_impl.dispatch(np.ndarray)
import ffopt
import ffopt.kernel  # replaces the loader and the rest (ffopt.kernel.loading)
if sys.argv[1] == "numba":  # numba's own, as without ffopt.kernel.loading
    caching.Cache.load_overload = numbas_loader
    nrtdynmod.compile_nrt_functions = numbas_runtime
    typeof.typeof_impl.register(np.ndarray)(numbas_typeof)
    codegen.JITCodeLibrary._unserialize = numbas_unserialize
run = ffopt.simulate("configs/paper.yaml", {"tasks": 2, "noise.variance": 1e-13})
sweep = ffopt.sweep_noise("configs/paper.yaml", [1e-14, 1e-13], 2, {"tasks": 2}, jobs=1)
# (numpy before 2.0 imports numpy.ma itself, with numpy)
imported = {name: name in sys.modules for name in
            ("numba.np.linalg", "numba.np.arrayobj", "numpy.ma")
            if not (name == "numpy.ma" and int(np.__version__.split(".")[0]) < 2)}  # fmt: skip
inverse = nb.njit(lambda a: np.linalg.inv(a))(np.array([[2.0, 0.0], [0.0, 4.0]]))
print(json.dumps({"imported": imported, "theta": run.tasks.theta.tolist(),
                  "sweep": sweep.theta.tolist(), "interval": sweep.interval.tolist(),
                  "inverse": inverse.tolist()}))
"""


def test_cached_code_loads_without_numbas_compile_set_up_and_runs_the_same():
    """A warm run and sweep load ffopt's cached machine code without numba's target-context
    refresh (``numba.np.linalg`` is not imported: half a second of every command), without
    importing ``numba.np.arrayobj`` for the environments or ``numpy.ma`` for typing arrays,
    with numba's runtime module loaded, not compiled, and without parsing the functions'
    bitcode; their results equal those of numba's own loader, runtime, typing and
    unserializing to the bit, and a compile afterwards still finds
    every implementation (``np.linalg.inv`` in a new function)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}

    def run(loader):
        done = subprocess.run([sys.executable, "-c", _CACHED_RUN, loader], check=True, cwd=ROOT,
                              env=env, capture_output=True, text=True)  # fmt: skip
        import json

        return json.loads(done.stdout.splitlines()[-1])

    run("ffopt")  # compiles, or loads, whatever the cache holds: warm from here on
    ours, numbas = run("ffopt"), run("numba")
    assert not any(ours["imported"].values()), ours["imported"]
    assert all(numbas["imported"].values()), numbas["imported"]
    for key in ("theta", "sweep", "interval"):
        assert ours[key] == numbas[key]
    assert ours["inverse"] == numbas["inverse"] == [[0.5, 0.0], [0.0, 0.25]]


@pytest.mark.parametrize("mode", ["none", "batch", "online", "online-iv"])
def test_the_rigid_body_and_two_state_forms_equal_the_fused_forms_bit_for_bit(mode, monkeypatch):
    """The paper's plant (a rigid body) takes the rigid-body form, which leaves out the terms
    with a structural zero: every signal and result equals the two-state and the fused forms'
    to the bit."""
    import ffopt.kernel.driver as driver_module
    from ffopt.simulation.run import kernel_inputs, run_lanes

    sets = ("estimator={mode: online, method: iv}",) if mode == "online-iv" else (
        f"estimator={{mode: {mode}}}",)  # fmt: skip
    loop = prepare(paper_experiment(*sets, "noise.variance=1e-13", "tasks=3"))
    inputs = kernel_inputs(loop)
    noise = np.random.default_rng(4).standard_normal((loop.n_samples, 5))
    delta = inputs.loop.plant_state_space.delta
    assert driver_module.stage_forms(inputs.coefficients, delta, inputs.changes) == ("two", "rigid")
    rigid = run_lanes(loop, noise, 3e-7, record=True, inputs=inputs)
    for forms in (("two", "two"), ("fused", "fused")):
        monkeypatch.setattr(driver_module, "stage_forms", lambda *args, forms=forms: forms)
        other = run_lanes(loop, noise, 3e-7, record=True, inputs=inputs)
        for name in ("theta", "sse", "max_error"):
            np.testing.assert_array_equal(getattr(rigid.tasks, name), getattr(other.tasks, name))
        for name in ("y0", "y_m", "u", "u_fb"):
            np.testing.assert_array_equal(getattr(rigid.signals, name),
                                          getattr(other.signals, name))  # fmt: skip


@pytest.mark.parametrize(
    "config, sets",
    [
        ("paper", ("estimator={mode: online}",)),  # the template driver, the rigid body
        ("paper", ("estimator={mode: online, method: iv}",)),  # recursive IV's own driver
        ("wafer_stage", ()),  # the row-by-row forms, batch LS
        ("paper_mass_change", ()),  # the switching plant
    ],
)
def test_a_driver_that_does_not_store_the_feedback_error_gives_the_same_bits(
    config, sets, monkeypatch
):
    """From :data:`UNKEPT_LANES` lanes on, unrecorded, the drivers compute ``e_fb = r_s -
    y_m`` again where it is read instead of storing it: both driver templates (the
    estimators' hooks never read ``e_fb``), the rigid body, the row-by-row forms (the wafer
    stage) and the switching plant give the same task results as the driver that stores it,
    to the bit; a recorded run keeps it (``e_fb`` is a signal).  (The sweeps of ``make
    paper``, batch LS, RLS, batch IV and batch OE, which take the unkept drivers, were
    compared with the stored form's: bit-identical.)"""
    import ffopt.kernel.driver as driver_module
    from ffopt.config import build_experiment, load_config
    from ffopt.kernel.plant import UNKEPT_LANES, keeps_feedback_error
    from ffopt.simulation.run import kernel_inputs, run_lanes

    assert keeps_feedback_error(UNKEPT_LANES - 1, False) and keeps_feedback_error(64, True)
    assert not keeps_feedback_error(UNKEPT_LANES, False)
    tasks = "tasks=6" if config == "paper_mass_change" else "tasks=3"  # its change: task 4
    experiment = build_experiment(load_config(ROOT / f"configs/{config}.yaml",
                                              [*sets, tasks]))  # fmt: skip
    loop = prepare(experiment)
    inputs = kernel_inputs(loop)
    noise = np.random.default_rng(7).standard_normal((loop.n_samples, UNKEPT_LANES + 1))
    scale = 3e-7 if config == "paper" else float(np.sqrt(experiment.noise_variance or 1e-16))
    unkept = run_lanes(loop, noise, scale, inputs=inputs)
    recorded = run_lanes(loop, noise, scale, record=True, inputs=inputs)
    monkeypatch.setattr(driver_module, "keeps_feedback_error", lambda *args: True)
    kept = run_lanes(loop, noise, scale, inputs=inputs)
    for name in ("theta", "sse", "max_error", "flags", "failed_at"):
        np.testing.assert_array_equal(getattr(unkept.tasks, name), getattr(kept.tasks, name))
        np.testing.assert_array_equal(getattr(recorded.tasks, name), getattr(kept.tasks, name))
    assert np.isfinite(unkept.tasks.theta).all() and np.ptp(unkept.tasks.sse[:, -1]) > 0
    h = recorded.history
    e_fb = loop.r_shaped[:, None] - recorded.signals.y_m[h:]
    np.testing.assert_array_equal(recorded.signals.e_fb[h:], e_fb)


#: A stand-in for a dispatcher whose cache has no index yet (``sys.argv[1]`` + ".nbi").
_UNCACHED = """
import sys
class Uncached:
    class _cache:
        class _cache_file:
            _index_path = sys.argv[1] + ".nbi"
"""

_AHEAD = (
    _UNCACHED
    + """
import os, sys, time
from pathlib import Path
from ffopt.kernel import ahead
from ffopt.kernel.output_error import oe_response
marker = Path(sys.argv[1])
wait = ahead.compile_in_child(lambda: marker.write_text(str(os.getpid())), [Uncached])
wait()
child = int(marker.read_text())
assert child != os.getpid()
ahead.CHILD_TIMEOUT = 0.5
start = time.monotonic()
ahead.compile_in_child(lambda: time.sleep(60), [Uncached])()  # stuck: killed at the timeout
assert time.monotonic() - start < 10
forks = []
os.fork = lambda: forks.append(1)
ahead.compile_in_child(lambda: None, [oe_response])()  # cached (the run before wrote it)
print("ok", forks)
"""
)


def test_compiling_ahead_forks_only_for_a_cold_cache_and_kills_a_stuck_child(tmp_path):
    """:func:`ffopt.kernel.ahead.compile_in_child`: a child runs the work and is waited for;
    one that does not finish is killed after the timeout; with the functions cached nothing
    is forked.  (In a fresh process: pytest's workers have threads, where nothing forks.)"""
    ffopt.simulate(PAPER)  # oe_response is in the cache from here on
    done = subprocess.run([sys.executable, "-c", _AHEAD, str(tmp_path / "marker")], cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True,
                          text=True, timeout=60)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["ok", "[]"]


_AHEAD_ORPHAN = (
    _UNCACHED
    + """
import os, signal, sys, time
from ffopt.kernel import ahead
before = set(os.listdir("/proc"))
ahead.compile_in_child(lambda: time.sleep(60), [Uncached])
time.sleep(0.5)
children = [p for p in os.listdir("/proc") if p.isdigit() and p not in before
            and open(f"/proc/{p}/stat").read().split()[3] == str(os.getpid())]
print(" ".join(children), flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""
)


def _process_state(pid: str) -> str | None:
    """The state letter of process ``pid`` (``Z``: exited, not yet reaped), None if gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return None


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the child is Linux-only")
def test_a_compiling_child_dies_with_its_killed_parent(tmp_path):
    """SIGKILL of a process while its child compiles ahead leaves no child running."""
    done = subprocess.run([sys.executable, "-c", _AHEAD_ORPHAN, str(tmp_path / "none")],
                          cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert done.returncode == -9
    children = done.stdout.split()
    assert len(children) == 1, done.stdout
    deadline = time.monotonic() + 10
    while _process_state(children[0]) not in (None, "Z") and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _process_state(children[0]) in (None, "Z")
