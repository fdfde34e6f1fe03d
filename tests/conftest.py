"""Shared fixtures: the paper's experiment built in code, and small helpers."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from ffopt.config import build_experiment, load_config

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.yaml"


def paper_experiment(*overrides: str):
    """The paper's case study (configs/paper.yaml) with optional ``--set`` overrides."""
    return build_experiment(load_config(PAPER, list(overrides)))


@pytest.fixture
def paper_config_path() -> Path:
    return PAPER


# CI (CI=true) runs a fixed set of examples so that a landing never depends on luck; locally
# hypothesis explores new examples every run.
from hypothesis import settings as _settings  # noqa: E402

_settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
if os.environ.get("CI"):
    _settings.load_profile("ci")
