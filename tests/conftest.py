"""Shared fixtures: the paper's experiment built in code, and small helpers."""

from __future__ import annotations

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
