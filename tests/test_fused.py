"""The fused pass (ffopt/kernel/fused.py) against the staged driver: the same bits, and where it
is taken."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import ffopt.kernel.driver as driver_module
from ffopt.config import build_experiment, load_config
from ffopt.kernel.fused import FUSED_LANES, Orders, driver_source, fusable
from ffopt.kernel.plant import stage_forms
from ffopt.simulation import prepare
from ffopt.simulation.run import _deltas, kernel_inputs, run_lanes
from tests.conftest import ROOT

#: Loops of each fused form and estimator: (config, overrides, recursive); 1-4 parameters.
CASES = {
    "rigid, RLS, 1 parameter": ("paper", [], True),
    "rigid, RLS, 4 parameters": ("paper", ["feedforward.basis=[velocity, acceleration, jerk, snap]",
                                           "feedforward.theta_init=[0, 0, 0, 0]"], True),
    "two states, RLS, 2 parameters": ("mass_damper", ["estimator.mode=online"], True),
    "two states, batch LS, 2 parameters": ("mass_damper", [], False),
    "rigid, none, 3 parameters": ("paper", ["estimator.mode=none",
                                            "feedforward.basis=[acceleration, jerk, snap]",
                                            "feedforward.theta_init=[1.5, 0, 1e-4]"], False),
}  # fmt: skip


def _bits(a: np.ndarray) -> np.ndarray:
    return a.view(np.uint64) if a.dtype == np.float64 else a


@pytest.mark.parametrize("case", sorted(CASES))
@settings(max_examples=5, deadline=None)
@given(
    sample_time=st.sampled_from([1e-3, 1e-4, 2e-5]),
    forgetting=st.sampled_from([1.0, 0.995]),
    update=st.sampled_from(["always", "moving"]),
    scale=st.sampled_from([0.0, 3e-7, 1e-2, 1e300]),
    lanes=st.sampled_from([16, 37, FUSED_LANES]),
    seed=st.integers(0, 2**32 - 1),
)
def test_the_fused_pass_gives_the_staged_drivers_bits(
    case, sample_time, forgetting, update, scale, lanes, seed
):
    """Every task result (estimate, errors, flags, the sample of a divergence) equals the
    staged driver's to the bit, at 1, 10 and 50 kHz, over two tasks (a batch estimate is used
    in the second), with forgetting, the excitation gate and noise that makes lanes diverge or
    a batch task singular (1e300)."""
    config, sets, recursive = CASES[case]
    more = [f"sample_time={sample_time}", "tasks=2"]
    more += (
        [f"estimator.forgetting={forgetting}", f"estimator.update={update}"] if recursive else []
    )
    loop = prepare(build_experiment(load_config(ROOT / f"configs/{config}.yaml", [*sets, *more])))
    inputs = kernel_inputs(loop)
    noise = np.random.default_rng(seed).standard_normal((loop.n_samples, lanes))
    forms = stage_forms(inputs.coefficients, _deltas(inputs.loop, inputs.coefficients)[0], None)
    assert fusable(forms, inputs.changes, False, lanes)  # this call takes the pass
    assert loop.experiment.estimator.driver().lane_step is not None
    fused = run_lanes(loop, noise, scale, inputs=inputs)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(driver_module, "fusable", lambda *args: False)
        staged = run_lanes(loop, noise, scale, inputs=inputs)
    for name in ("theta", "sse", "max_error", "flags", "failed_at"):
        a, b = getattr(fused.tasks, name), getattr(staged.tasks, name)
        assert np.array_equal(_bits(a), _bits(b)), name
    if scale == 1e300 and recursive:  # RLS on such noise overflows: every divergence marked
        assert (fused.tasks.failed_at >= 0).all()


def test_the_pass_is_taken_only_where_it_is_written_for():
    """Wide unrecorded blocks (``e_fb`` unstored) of a fixed two-state plant and controller, at
    most :data:`FUSED_LANES` lanes: a sweep's blocks are never wider."""
    from ffopt.sweep.plan import LANES

    assert LANES <= FUSED_LANES
    assert fusable(("two", "rigid"), None, False, FUSED_LANES)
    assert fusable(("two", "two"), None, False, 16)
    assert not fusable(("two", "rigid"), None, False, FUSED_LANES + 1)
    assert not fusable(("two", "rigid"), None, True, 64)  # e_fb kept: runs, narrow blocks
    assert not fusable(("two", "rows"), None, False, 64)  # higher orders: passes per row
    assert not fusable(("two", "switching"), ("a change",), False, 64)


def test_the_pass_has_no_loop_inside_its_loop_over_the_lanes():
    """What makes LLVM vectorise it (ffopt/kernel/fused.py): inside ``for r in range(n_lanes)``
    every line is straight-line code, each lane array a row of one flat array at a literal
    offset."""
    from ffopt.estimators.rls import drive_rls

    source = driver_source("probe", "two", Orders(3, 5, 3), drive_rls.lane_step)
    lines = source.splitlines()
    start = next(i for i, line in enumerate(lines) if line.strip() == "for r in range(n_lanes):")
    depth = len(lines[start]) - len(lines[start].lstrip())
    body = []
    for line in lines[start + 1 :]:
        if len(line) - len(line.lstrip()) <= depth:
            break
        body.append(line.strip())
    assert body and not any(line.startswith(("for ", "while ")) for line in body)
    assert all("[r]" not in line and "[r, " not in line for line in body)  # only lanes[N + r]
    assert any("lanes[" in line for line in body)
