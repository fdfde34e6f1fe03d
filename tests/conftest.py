"""Shared fixtures: the paper's experiment built in code, and small helpers."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ffopt.config import build_experiment, load_config

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.yaml"


def paper_experiment(*overrides: str):
    """The paper's case study (configs/paper.yaml) with optional ``--set`` overrides."""
    return build_experiment(load_config(PAPER, list(overrides)))


def kill_mid_sweep_then_resume(args: list[str], tmp_path: Path, total: int) -> tuple[Path, Path]:
    """Run ``ffopt ARGS -o killed.h5`` (ARGS ends in ``-q``), SIGKILL its process group once
    three of its ``total`` shards are committed, run it again without ``-q`` (it must say it
    resumes) and once more uninterrupted into whole.h5; returns (killed.h5, whole.h5)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    killed = tmp_path / "killed.h5"
    parts = Path(str(killed) + ".parts")
    proc = subprocess.Popen([sys.executable, "-m", "ffopt", *args, "-o", str(killed)], env=env,
                            cwd=tmp_path, start_new_session=True)  # fmt: skip
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list(parts.glob("*.npz"))) < 3:
        if proc.poll() is not None:
            break
        time.sleep(0.005)
    assert proc.poll() is None, "the sweep finished before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its workers, at an arbitrary instant
    proc.wait()
    committed = len(list(parts.glob("*.npz")))
    assert 3 <= committed < total and not killed.exists()
    resumed = subprocess.run([sys.executable, "-m", "ffopt", *args[:-1], "-o", str(killed)],
                             env=env, cwd=tmp_path, capture_output=True, text=True)  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr
    assert "resuming" in resumed.stdout
    whole = tmp_path / "whole.h5"
    assert subprocess.run([sys.executable, "-m", "ffopt", *args, "-o", str(whole)], env=env,
                          cwd=tmp_path).returncode == 0  # fmt: skip
    return killed, whole


@pytest.fixture
def paper_config_path() -> Path:
    return PAPER


@pytest.fixture
def pooled(monkeypatch):
    """Sweeps of this test run their shards on ``jobs`` worker processes however small they
    are (``ffopt.sweep.runner.IN_PROCESS_STEPS``: small ones run in the sweep's own process)."""
    import ffopt.sweep.runner

    monkeypatch.setattr(ffopt.sweep.runner, "IN_PROCESS_STEPS", 0)


# CI (CI=true) runs a fixed set of examples so that a landing never depends on luck; locally
# hypothesis explores new examples every run.
from hypothesis import settings as _settings  # noqa: E402

_settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
if os.environ.get("CI"):
    _settings.load_profile("ci")


@pytest.fixture(autouse=True)
def _terminal_width(monkeypatch):
    """Every test sees a 120-column terminal (what ffopt assumes for output that is not a
    terminal), whatever the caller's COLUMNS: under pytest-xdist the workers inherit 80, which
    folds the tables' headers.  Tests of narrow terminals set their own."""
    monkeypatch.setenv("COLUMNS", "120")
