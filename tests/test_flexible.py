"""Flexible plants (paper eq. 36) and bases that do not span the plant (docs/theory.md §3)."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from scipy import signal
from typer.testing import CliRunner

from ffopt.cli import app
from ffopt.config import build_experiment, dump_config, load_config
from ffopt.simulation import prepare, simulate
from ffopt.sweep import make_plan, run_sweep
from ffopt.systems import ContinuousTransferFunction, FlexibleMode, FlexiblePlant
from ffopt.theory import predict
from tests.conftest import ROOT

runner = CliRunner()
FLEXIBLE = ROOT / "configs" / "flexible.yaml"
TS = 1e-3
PLANTS = {
    "one mode": FlexiblePlant(2.5, (FlexibleMode(60.0, 0.02, 0.1),)),
    "two modes, velocity gain": FlexiblePlant(
        1.5, (FlexibleMode(45.0, 0.05, 0.2, 1e-3), FlexibleMode(150.0, 0.01, -0.05))
    ),
}


@pytest.mark.parametrize("name", PLANTS)
def test_flexible_kind_equals_the_same_plant_as_a_transfer_function(name):
    plant = PLANTS[name]
    num, den = plant.continuous()
    ours = plant.discretize(TS)
    tf = ContinuousTransferFunction(tuple(num), tuple(den), "zoh").discretize(TS)
    np.testing.assert_allclose(ours.num, tf.num, rtol=0, atol=1e-12 * np.max(np.abs(tf.num)))
    np.testing.assert_allclose(ours.den, tf.den, rtol=0, atol=1e-12)


def _zoh_response_from_continuous(plant: FlexiblePlant, w: np.ndarray, terms: int = 4000):
    """The ZOH-sampled response from the continuous eq. (36) alone (scipy.signal.freqs):
    P_d(e^{jwT}) = sum_k P(j(w + k ws)) (1 - e^{-jwT}) / (j (w + k ws) T)."""
    num, den = plant.continuous()
    ws = 2 * np.pi / TS
    total = np.zeros(w.size, dtype=complex)
    for k in range(-terms, terms + 1):
        nu = w + k * ws
        _, p = signal.freqs(num, den, worN=nu)
        total += p * (1 - np.exp(-1j * w * TS)) / (1j * nu * TS)
    return total


@pytest.mark.parametrize("name", PLANTS)
def test_frequency_response_matches_continuous_eq_36_at_low_frequency_and_near_the_modes(name):
    plant = PLANTS[name]
    freqs = [0.5, 2.0, 5.0] + [m.frequency * f for m in plant.modes for f in (0.9, 1.0, 1.1)]
    w = 2 * np.pi * np.asarray(freqs)
    ours = plant.discretize(TS).frequency_response(w)
    terms = 4000
    reference = _zoh_response_from_continuous(plant, w, terms)
    # the alias sum's tail: a velocity gain c makes |P(j nu)| ~ c / nu, so the terms beyond K
    # add up to about 2 c |1 - e^{-jwT}| / (ws^2 T K); the rigid body's ~1/nu^3 tail is tiny
    ws = 2 * np.pi / TS
    c = sum(abs(m.velocity_gain) for m in plant.modes)
    tail = 2 * c * np.abs(1 - np.exp(-1j * w * TS)) / (ws**2 * TS * terms)
    assert np.all(np.abs(ours - reference) <= 2e-6 * np.abs(reference) + 2 * tail)
    # and at low frequency the sampled plant is the continuous one, delayed half a sample
    _, continuous = signal.freqs(*plant.continuous(), worN=w[:3])
    np.testing.assert_allclose(ours[:3] * np.exp(1j * w[:3] * TS / 2), continuous, rtol=1e-4)


def _regression_from_truth(loop, res):
    """phi0 = Psi(q) y0 and ubar = B(q) u from the noise-free output and the input, here."""
    g = loop.feedforward.basis
    phi = np.stack([np.convolve(res.y0, row)[: res.y0.size] for row in g], axis=1)
    ubar = np.convolve(res.u, loop.feedforward.shaper)[: res.u.size]
    return phi, ubar


def test_non_spanning_noise_free_estimate_is_the_least_squares_fit_and_the_theory_at_zero():
    loop = prepare(build_experiment(load_config(FLEXIBLE, ["tasks=3"])))
    assert loop.feedforward.theta_true is None  # [acceleration, snap] does not span eq. (36)
    res = simulate(loop)
    phi, ubar = _regression_from_truth(loop, res)
    theory = predict(loop, 0.0).theta
    starts = loop.reference.task_starts
    for j in range(3):
        lo, hi = starts[j], starts[j + 1]
        scale = np.linalg.norm(phi[lo:hi], axis=0)
        oracle = np.linalg.lstsq(phi[lo:hi] / scale, ubar[lo:hi], rcond=None)[0] / scale
        # to 1e-9 of each parameter, or of the parameter that alone would explain ubar (the
        # snap parameter is small: its share of the fit, not its digits, is what is known)
        size = np.abs(oracle) + np.linalg.norm(ubar[lo:hi]) / scale
        assert np.all(np.abs(res.tasks.theta[j] - oracle) <= 1e-9 * size), j
        assert np.all(np.abs(theory[j] - oracle) <= 1e-9 * size), j


def test_non_spanning_runs_and_sweeps_store_the_noise_free_reference(tmp_path):
    out = tmp_path / "flex.h5"
    res = runner.invoke(app, ["run", str(FLEXIBLE), "-o", str(out), "--set", "tasks=2",
                              "--set", "noise.variance=1e-13"])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "theta (noise-free)" in res.output and "theta0" not in res.output.split("per task")[1]
    with h5py.File(out) as f:
        assert "theta_true" not in f["model"] and "theta_projection" in f["model"]
        assert f["tasks/theta_noise_free"].shape == (2, 2)
        assert not f["model"].attrs["basis_spans_plant"]
    clean = simulate(prepare(build_experiment(load_config(FLEXIBLE, ["tasks=2"]))))
    with h5py.File(out) as f:
        np.testing.assert_array_equal(f["tasks/theta_noise_free"][()], clean.tasks.theta)
    sweep = tmp_path / "s.h5"
    args = ["--levels", "1e-13", "--realizations", "4", "--set", "tasks=2", "-q", "-o", sweep]
    res = runner.invoke(app, ["sweep", "noise", str(FLEXIBLE), *map(str, args)])
    assert res.exit_code == 0, res.output
    with h5py.File(sweep) as f:
        free = f["sweep/theta_noise_free"][()]
        np.testing.assert_array_equal(free, clean.tasks.theta)
        np.testing.assert_allclose(f["sweep/relative_bias"][()],
                                   f["sweep/theta_mean"][()] / free - 1, rtol=1e-14)  # fmt: skip
        assert "theta_true" not in f["sweep"] and f.attrs["bias_reference"] == "noise-free"


def test_monte_carlo_agrees_with_the_general_theory_for_a_non_spanning_basis(tmp_path):
    # closed loop, [acceleration, snap] on a rigid body + 60 Hz mode, three visible-bias levels
    cfg = load_config(FLEXIBLE, ["tasks=2"])
    exp = build_experiment(cfg)
    loop = prepare(exp)
    R = 200
    plan = make_plan(exp, dump_config(cfg), np.array([1e-14, 1e-13, 1e-12]), R, loop.n_samples)
    out = run_sweep(plan, tmp_path / "mc.h5")
    free = out.theta_noise_free
    mc_bias = out.statistics.mean - free
    theory_bias = out.theory - free
    print(f"MC bias {mc_bias.reshape(-1)}\ntheory bias {theory_bias.reshape(-1)}")
    assert np.all(np.abs(mc_bias[..., 0] / free[..., 0]) > 0.005)  # visible: > 0.5 %
    allowed = np.maximum(0.05 * np.abs(mc_bias), 2.968 * out.statistics.standard_error)
    assert np.all(np.abs(mc_bias - theory_bias) <= allowed)
    # and the spread, within three sampling errors of a standard deviation
    sd, theory_sd = out.statistics.std, out.theory_std
    assert np.all(np.abs(sd - theory_sd) <= 3 * theory_sd / np.sqrt(2 * (R - 1)))


@pytest.mark.parametrize(
    ("mode", "message"),
    [
        ("{frequency: 60.0, damping: -0.01, gain: 0.1}",
         "plant.modes.0.damping: Input should be greater than or equal to 0"),
        ("{frequency: 600.0, damping: 0.01, gain: 0.1}",
         "plant.modes.0.frequency: 600 Hz is not below the Nyquist frequency 500 Hz"),
        ("{frequency: 0.0, damping: 0.01, gain: 0.1}",
         "plant.modes.0.frequency: Input should be greater than 0"),
    ],
)  # fmt: skip
def test_flexible_plants_that_make_no_physical_sense_are_refused(mode, message):
    res = runner.invoke(app, ["validate", str(FLEXIBLE), "--set",
                              f"plant={{kind: flexible, mass: 2.5, modes: [{mode}]}}"])  # fmt: skip
    assert res.exit_code == 2, res.output
    assert message in res.output and "Traceback" not in res.output


def test_spanning_cases_keep_theta0():
    from tests.conftest import paper_experiment

    loop = prepare(paper_experiment())
    assert loop.feedforward.theta_true is not None
    res = simulate(loop)
    assert res.theta_noise_free is None  # theta0 is the reference there
    np.testing.assert_allclose(loop.feedforward.theta_projection.theta, [2.0], rtol=1e-14)
