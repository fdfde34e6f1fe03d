"""Plants that change during a run (config ``plant.changes``).

References: two LTI simulations by scipy.signal.lfilter stitched at the change (the second
started from the first one's memory by lfiltic), a closed loop re-simulated sample by sample in
this file with switching coefficients, and the known truth of noise-free estimation (theta0 of
the mass in force, eq. 40: theta0 = m for the acceleration basis with C_r = B of the initial
plant scaled by m / m0).
"""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from ffopt.cli import app
from ffopt.errors import InputError, RunFailure
from ffopt.kernel.plant import switching_plant_response
from ffopt.simulation import prepare, simulate
from ffopt.simulation.noise import noise_signal
from tests.conftest import PAPER, ROOT, paper_experiment

runner = CliRunner()
MASS_CHANGE = ROOT / "configs" / "paper_mass_change.yaml"
CHANGE = "plant.changes=[{from_task: 3, mass: 2.5}]"


def _loop(*sets):
    return prepare(paper_experiment("tasks=4", *sets))


def test_before_the_change_the_run_is_the_run_without_it_bit_for_bit():
    plain = simulate(_loop("estimator={mode: batch}", "noise.variance=1e-13"))
    changed_loop = _loop("estimator={mode: batch}", "noise.variance=1e-13", CHANGE)
    changed = simulate(changed_loop)
    start = changed_loop.changes[0].start
    assert start == changed_loop.reference.task_starts[2]
    for name in ("u", "y0", "y_m", "u_fb", "u_ff", "theta"):
        np.testing.assert_array_equal(getattr(changed, name)[:start], getattr(plain, name)[:start])
    assert not np.array_equal(changed.y0[start + 5 :], plain.y0[start + 5 :])


def test_a_change_equals_two_lti_runs_stitched_at_the_change_from_the_same_state():
    loop = _loop("estimator={mode: online, forgetting: 0.995}", "noise.variance=1e-13",
                 "plant.changes=[{at_time: 1.5005, mass: 3.0}]")  # fmt: skip
    res = simulate(loop)
    k = loop.changes[0].start
    assert k == 1501  # the first sample at or after 1.5005 s
    first, second = loop.plant_state_space, loop.changes[0].state_space
    u = res.u
    # independent: shift-form matrices A_d = I + delta, the state carried over at the change
    # (the force u(k-1) acts on the plant in force at k-1), written here
    x, y = np.zeros(2), np.zeros(u.size)
    for i in range(u.size):
        y[i] = first.c @ x
        plant = first if i < k else second
        x = (np.eye(2) + plant.delta) @ x + plant.b * u[i]
    scale = np.max(np.abs(res.y0))
    np.testing.assert_allclose(res.y0, y, rtol=0, atol=1e-12 * scale)
    # and the plain twin of the switching stage, bit for bit
    delta = np.stack([first.delta, second.delta])
    b, c = np.stack([first.b, second.b]), np.stack([first.c, second.c])
    twin = switching_plant_response(delta, b, c, np.array([0, k]), u)
    np.testing.assert_array_equal(res.y0, twin)
    # the position does not jump at the change
    step = np.abs(np.diff(res.y0))
    assert step[k - 1] <= 2 * np.max(step[k - 20 : k - 1]) + 1e-12


def _resimulate_batch(loop, noise):
    """Procedure 1 with switching plant matrices (shift form, the state carried over at each
    change) and the controller's difference equation, sample by sample, written here."""
    segments = loop.segments
    c = loop.discrete_feedback
    shaper, basis = loop.feedforward.shaper, loop.feedforward.basis
    n = loop.n_samples
    r, rs = loop.reference.r, loop.r_shaped
    y0, u, ufb, e = (np.zeros(n) for _ in range(4))
    theta = loop.feedforward.theta_init.copy()
    tasks = []
    normal, rhs = np.zeros((1, 1)), np.zeros(1)

    def past(x, k, i):
        return x[k - i] if k >= i else 0.0

    x = np.zeros(2)
    for k in range(n):
        if k > 0:  # u(k-1) acts on the plant in force at k-1
            plant = [s for s in segments if s.start <= k - 1][-1].state_space
            x = (np.eye(2) + plant.delta) @ x + plant.b * u[k - 1]
        y0[k] = x[0]
        ym = y0[k] + noise[k]
        e[k] = rs[k] - ym
        ufb[k] = sum(c.num[i] * past(e, k, i) for i in range(c.num.size)) - sum(
            c.den[i] * past(ufb, k, i) for i in range(1, c.den.size))  # fmt: skip
        ym_past = [past(y0, k, i) + (noise[k - i] if k >= i else 0.0) for i in range(3)]
        phi = np.array([sum(basis[0, i] * ym_past[i] for i in range(basis.shape[1]))])
        ubar = sum(shaper[i] * past(u, k, i) for i in range(1, shaper.size))
        normal += np.outer(phi, phi)
        rhs += phi * ubar
        uff = theta @ np.array([sum(basis[0, i] * past(r, k, i) for i in range(3))])
        u[k] = ufb[k] + uff
        if k + 1 in loop.reference.task_starts[1:]:
            theta = np.linalg.solve(normal, rhs)
            tasks.append(theta.copy())
            normal, rhs = np.zeros((1, 1)), np.zeros(1)
    return y0, u, np.array(tasks)


def test_closed_loop_with_a_change_equals_a_resimulation_with_switching_coefficients():
    loop = _loop("estimator={mode: batch}", "noise.variance=1e-13", CHANGE)
    noise = noise_signal(1e-13, loop.n_samples, 5)
    ours = simulate(loop, noise=noise)
    y0, u, tasks = _resimulate_batch(loop, noise)
    np.testing.assert_allclose(ours.y0, y0, rtol=0, atol=1e-10 * np.max(np.abs(y0)))
    np.testing.assert_allclose(ours.u, u, rtol=0, atol=1e-9 * np.max(np.abs(u)))
    np.testing.assert_allclose(ours.tasks.theta, tasks, rtol=1e-9)


def test_noise_free_batch_is_exact_one_task_after_the_change():
    loop = _loop("estimator={mode: batch}", CHANGE, "tasks=5")
    res = simulate(loop)
    # theta0 of the plant in force at each task's end: 2 before, m * (m0/m0) = 2.5 after
    truth = loop.theta_true_per_task()[:, 0]
    np.testing.assert_allclose(truth, [2, 2, 2.5, 2.5, 2.5], rtol=1e-12)
    # Procedure 1: the estimate from task 3's data is the new theta0, used from task 4 on
    np.testing.assert_allclose(res.tasks.theta[2:, 0], 2.5, rtol=1e-10)
    np.testing.assert_allclose(res.tasks.theta[1, 0], 2.0, rtol=1e-10)
    # as after the first task of a fixed plant: task 4 carries only the decaying transient of
    # task 3's error, task 5 is exact to round-off
    assert res.tasks.rms_error[3] < 1e-4 * res.tasks.rms_error[2]
    assert res.tasks.rms_error[4] < 1e-9 * res.tasks.rms_error[2]


def test_noise_free_online_reconverges_within_the_task_of_the_change():
    loop = _loop("estimator={mode: online, forgetting: 0.99}", CHANGE)
    res = simulate(loop)
    k = loop.changes[0].start
    np.testing.assert_allclose(res.theta[k - 1, 0], 2.0, rtol=1e-6)
    np.testing.assert_allclose(res.tasks.theta[2, 0], 2.5, rtol=1e-4)  # end of task 3
    error = np.abs(res.theta[k:, 0] / 2.5 - 1)
    settled = k + int(np.nonzero(error > 0.01)[0][-1]) + 1  # stays within 1 % from here
    move = loop.reference.task_starts[3] - k
    assert settled - k < move / 4


def test_tables_and_files_compare_with_the_theta0_in_force(tmp_path):
    out = tmp_path / "c.h5"
    res = runner.invoke(app, ["run", str(PAPER), "--set", "tasks=4", "--set", CHANGE,
                              "--set", "estimator={mode: batch}", "-o", str(out)])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "plant change from task 3" in res.output and "theta0 2.5" in res.output
    with h5py.File(out) as f:
        ch = f["model/changes"]
        loop = _loop("estimator={mode: batch}", CHANGE)
        np.testing.assert_array_equal(ch["start"][()], [loop.reference.task_starts[2]])
        np.testing.assert_array_equal(ch["plant_num"][()], [loop.changes[0].plant.num])
        np.testing.assert_array_equal(ch["plant_den"][()], [loop.changes[0].plant.den])
        np.testing.assert_allclose(ch["theta_true"][()], [[2.5]], rtol=1e-12)
        assert ch["phase_margin_deg"][0] == pytest.approx(loop.changes[0].margins.phase_margin_deg)
        np.testing.assert_allclose(f["tasks/theta_true"][:, 0], [2, 2, 2.5, 2.5], rtol=1e-12)


def test_the_loop_must_be_stable_with_every_plant():
    with pytest.raises(RunFailure, match=r"plant\.changes\.0: the closed loop is unstable"):
        _loop("plant.changes=[{from_task: 2, mass: 0.0005}]")


@pytest.mark.parametrize(
    "change, message",
    [
        ("[{from_task: 9, mass: 2.5}]", r"plant\.changes\.0\.from_task: must be between 2 and"),
        ("[{from_task: 1, mass: 2.5}]", r"plant\.changes\.0\.from_task: must be between 2 and"),
        ("[{mass: 2.5}]", r"plant\.changes\.0: give exactly one of from_task and at_time"),
        ("[{from_task: 2, at_time: 1.0, mass: 2.5}]", r"exactly one of from_task and at_time"),
        ("[{from_task: 2}]", r"plant\.changes\.0: lists no plant field"),
        ("[{from_task: 2, kind: discrete}]", r"plant\.changes\.0\.kind: a change keeps"),
        ("[{from_task: 2, masss: 2.5}]", r"plant\.changes\.0\.masss: is not a setting of kind"),
        ("[{from_task: 2, mass: -1}]", r"plant\.changes\.0\.mass: Input should be greater"),
        (
            "[{from_task: 3, mass: 2.5}, {from_task: 2, mass: 3}]",
            r"plant\.changes\.1\.from_task: task 2 is not after task 3",
        ),
        ("[{at_time: 99.0, mass: 2.5}]", r"plant\.changes\.0\.at_time: must lie inside the run"),
    ],
)
def test_bad_changes_name_their_field(change, message):
    with pytest.raises(InputError, match=message):
        _loop(f"plant.changes={change}")


def test_bad_change_through_the_cli_exits_2_with_its_line(tmp_path):
    text = MASS_CHANGE.read_text().replace("from_task: 5", "from_task: 50")
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    res = runner.invoke(app, ["run", str(bad), "-o", str(tmp_path / "x.h5")])
    assert res.exit_code == 2
    line = next(i for i, t in enumerate(text.splitlines(), 1) if "from_task: 50" in t)
    assert f"bad.yaml:{line}: plant.changes.0.from_task: must be between 2" in res.output


def test_flexible_plant_changes_its_modes_and_gets_no_theta0():
    flex = ROOT / "configs" / "flexible.yaml"
    from ffopt.config import build_experiment, load_config

    cfg = load_config(flex, ["tasks=3", "plant.changes=[{from_task: 2, modes: [{frequency: "
                             "80.0, damping: 0.02, gain: 0.5}]}]"])  # fmt: skip
    loop = prepare(build_experiment(cfg))
    assert loop.changes[0].theta_true is None and loop.theta_true_per_task() is None
    res = simulate(loop)
    assert res.theta_noise_free is not None  # biases against the noise-free estimates
    assert np.all(np.isfinite(res.y0))
