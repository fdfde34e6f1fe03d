"""The spread theory after the first task, and where the first-order theory does not hold
(docs/theory.md §4): the cases an outside audit found wrong, as Monte Carlo tests."""

from __future__ import annotations

import numpy as np
import pytest

import ffopt
from ffopt.errors import InputError
from ffopt.simulation import prepare
from tests.conftest import paper_experiment

REALIZATIONS = 300
#: the relative standard error of a sample standard deviation of 300 Gaussian draws
SD_ERROR = 1 / np.sqrt(2 * (REALIZATIONS - 1))


def _sweep(tmp_path, example, level, overrides):
    overrides = {"tasks": 3, **overrides}
    return ffopt.sweep_noise(ffopt.example(example), [level], realizations=REALIZATIONS,
                             overrides=overrides, out=tmp_path / "s.h5")  # fmt: skip


@pytest.mark.parametrize(
    ("example", "level", "overrides"),
    [
        # open-loop LS from theta_init 1.5: the estimate in use carries its spread into the next
        # task's (without the inherited term, task 2/3 theory 0.64x/0.37x the Monte Carlo sd)
        (
            "paper",
            1e-12,
            {
                "feedback": {"kind": "none"},
                "feedforward.theta_init": [1.5],
                "estimator": {"mode": "batch"},
            },
        ),
        # batch IV on a basis that does not span the plant: the mean follows the parameter in
        # use (without the term, task 2 theory 0.1x the Monte Carlo sd)
        ("flexible", 1e-21, {"estimator": {"mode": "batch", "method": "iv"}}),
    ],
    ids=["open-loop-ls", "flexible-iv"],
)
def test_spread_theory_holds_after_the_first_task(tmp_path, example, level, overrides):
    """Tasks 2 and 3: theory within three standard errors of the Monte Carlo sd."""
    sweep = _sweep(tmp_path, example, level, overrides)
    ratio = sweep.std[0, 1:] / sweep.theory_std[0, 1:]
    assert np.all(np.abs(ratio - 1) < 3 * SD_ERROR), ratio


def test_delayed_instrument_is_refused_where_the_basis_does_not_span_the_plant():
    """flexible plant, [acceleration], d = 3: the equation error's (A - Psi theta) y0 part is
    driven by S v and correlates with y_m(k - d) at every lag (Monte Carlo minus theory was
    +1.16e-3 +- 0.27e-3 at 1e-13); refused with the field named, where the same instrument on
    a spanning basis is accepted."""
    flexible = ffopt.example("flexible")
    estimator = {"mode": "batch", "method": "iv", "instrument": {"kind": "delayed", "delay": 3}}
    cfg = ffopt.load_config(
        flexible,
        {
            "feedforward.basis": ["acceleration"],
            "feedforward.theta_init": [0.0],
            "estimator": estimator,
        },
    )
    with pytest.raises(InputError, match=r"estimator\.instrument\.kind: delayed needs a basis"):
        ffopt.simulate(cfg)
    prepare(
        paper_experiment(
            "estimator={mode: batch, method: iv, instrument: {kind: delayed, delay: 3}}"
        )
    )  # the paper's basis spans its plant: accepted


def test_delayed_instruments_second_order_bias_is_predicted(tmp_path):
    """The paper case with z = Psi(q) y_m(k - 3) at 3e-12: the instrument's noise times the
    regressor's (20 % of Z^T Phi at 1e-11) biases the mean by +0.71 %, which the theory
    predicts (theory/spread.py product_bias); 20000 realizations put theta0 about 6 standard
    errors away and the theory within 3.5."""
    estimator = {"mode": "batch", "method": "iv", "instrument": {"kind": "delayed", "delay": 3}}
    sweep = ffopt.sweep_noise(ffopt.example("paper"), [3e-12], realizations=20000,
                              overrides={"tasks": 1, "estimator": estimator},
                              out=tmp_path / "d.h5")  # fmt: skip
    theory, mean, se = sweep.theory[0, 0, 0], sweep.mean[0, 0, 0], sweep.standard_error[0, 0, 0]
    assert 0.006 < theory / 2.0 - 1 < 0.008
    assert abs(mean - theory) < 3.5 * se
    assert abs(mean - 2.0) > 3.5 * se  # the bias is real: theta0 is not the mean
    assert sweep.theory_noise_share[0, 0] < 0.1


def test_a_note_says_where_the_first_order_theory_does_not_apply(tmp_path):
    """The flexible plant with [acceleration, snap] and IV: at 1e-21 the theory holds (the
    spread above within 3 standard errors), at 1e-15 the snap regressor's noise is ten times
    its signal and the theory is off 5-250x: the share says so, and a note names the level."""
    with pytest.warns(UserWarning, match=r"does not apply at noise variance 1e-15"):
        sweep = ffopt.sweep_noise(ffopt.example("flexible"), [1e-21, 1e-15], realizations=20,
                                  overrides={"tasks": 2,
                                             "estimator": {"mode": "batch", "method": "iv"}},
                                  out=tmp_path / "f.h5")  # fmt: skip
    share = sweep.theory_noise_share
    assert np.all(share[0] < 0.1) and np.all(share[1] > 1)
    assert any("1e-15" in n for n in sweep.notes)
    paper = _sweep(tmp_path, "paper", 1e-12, {"estimator": {"mode": "batch"}})
    assert np.all(paper.theory_noise_share < 1e-3) and not paper.notes
