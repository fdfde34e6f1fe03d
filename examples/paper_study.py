"""The paper's case study and a small least-squares-versus-noise study, through the Python API.

Run from the project folder (the test suite runs it with few realizations):

    python examples/paper_study.py --out runs/example --realizations 200 [--force]

It simulates the 2 kg stage of the paper online (RLS) without and with noise (Figs. 4-5), then
sweeps the noise variance for batch least squares and batch instrumental variables, and draws
one figure: the estimates against time, and the relative bias against the noise variance with
the bias theory.  It prints the per-task table and the sweep table as pandas DataFrames, and
writes the runs, the sweeps and a report beside the figure.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

import ffopt

LEVELS = [1e-15, 1e-14, 1e-13, 1e-12]  # noise variances [m^2]


def main(out: Path, realizations: int, force: bool = False) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    figure = out / "paper_study.png"
    if figure.exists() and not force:
        raise SystemExit(f"{figure}: already exists; pass --force to overwrite it")
    paper = ffopt.load_config("configs/paper.yaml")
    clean = ffopt.simulate(paper, out=out / "online-noise-free.h5", force=force)
    noisy = ffopt.simulate(paper, {"name": "online-noisy", "noise.variance": 1e-13},
                           out=out / "online-noisy.h5", force=force)  # fmt: skip
    print(noisy.to_dataframe().to_string())

    batch = ffopt.load_config("configs/paper_bias_sweep.yaml")
    ls = ffopt.sweep_noise(batch, LEVELS, realizations, out=out / "sweep-ls.h5", force=force)
    iv = ffopt.sweep_noise(batch, LEVELS, realizations, {"name": "bias-sweep-iv",
                           "estimator.method": "iv"}, out=out / "sweep-iv.h5",
                           force=force)  # fmt: skip
    table = ls.to_dataframe().xs(ls.theta.shape[2], level="task")  # the last task
    print(table[["mean", "std", "theory", "relative_bias", "theory_relative_bias"]].to_string())

    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4), layout="constrained")
    truth = float(clean.model.theta_true[0])
    left.axhline(truth, color="k", ls=":", lw=1, label="θ0 = m0")
    for run, label in ((clean, "noise-free"), (noisy, "σ_v² = 1e-13 m²")):
        left.plot(run.signals.t, run.signals.theta[:, 0], label=label)
    left.set(xlabel="time [s]", ylabel="θ (acceleration) [kg]", ylim=(1.6, 2.1),
             title="online RLS from θ = 0 (Fig. 4)")  # fmt: skip
    left.legend()
    last = -1
    for sweep, label in ((ls, "least squares"), (iv, "instrumental variables")):
        lo, hi = sweep.mean_interval[:, last, 0, 0], sweep.mean_interval[:, last, 0, 1]
        ref = sweep.reference[:, last, 0]
        bias = sweep.relative_bias[:, last, 0]
        line = right.semilogx(sweep.noise_variance, bias, "o-", label=f"{label} (MC mean)")[0]
        right.fill_between(sweep.noise_variance, lo / ref - 1, hi / ref - 1, alpha=0.25,
                           color=line.get_color())  # fmt: skip
        right.semilogx(sweep.noise_variance, sweep.theory_relative_bias[:, last, 0], "x--",
                       color=line.get_color(), label=f"{label} (theory)")  # fmt: skip
    right.set(xlabel="noise variance σ_v² [m²]", ylabel="relative bias θ/θ0 − 1",
              title=f"batch, after the last task ({realizations} realizations)")  # fmt: skip
    right.legend()
    fig.savefig(figure, dpi=120)
    result = ffopt.report([clean, noisy, ls, iv], out / "report", force=force)
    print(f"wrote {figure} and {result.html}")
    return figure


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/example"))
    parser.add_argument("--realizations", type=int, default=200)
    parser.add_argument("--force", action="store_true", help="replace earlier outputs")
    args = parser.parse_args()
    try:
        main(args.out, args.realizations, args.force)
    except ffopt.errors.InputError as exc:  # e.g. an output of an earlier run: --force
        raise SystemExit("\n".join(exc.lines)) from None
