"""pytest, for the doctests of ``ffopt/__init__.py`` and ``ffopt/api``: they read the configs of
``configs/``, so they run in the project folder wherever pytest was started."""

from pathlib import Path

import pytest
from _pytest.doctest import DoctestItem

ROOT = Path(__file__).resolve().parent


@pytest.fixture(autouse=True)
def _doctests_run_in_the_project_folder(request, monkeypatch):
    if isinstance(request.node, DoctestItem):
        monkeypatch.chdir(ROOT)
