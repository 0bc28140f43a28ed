"""Fixtures shared by every test module."""
from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def solver_cache(tmp_path_factory):
    """One folder of compiled solvers for the whole session (each problem compiles once)."""
    return tmp_path_factory.mktemp("solver-cache")


@pytest.fixture(autouse=True)
def _private_solver_cache(solver_cache, monkeypatch):
    """Keep compiled solvers out of the user's own cache, here and in every process a test starts."""
    monkeypatch.setenv("TUBEPLAN_CACHE", str(solver_cache))


@pytest.fixture(scope="module")
def corridor():
    """The corridor mission's loop context, uncompiled (tests of the closed loop)."""
    from tubeplan.control.missioncontext import build_context
    from tubeplan.model.missionfile import load_mission

    return build_context(load_mission(Path(__file__).parent / "fixtures" / "corridor.yaml"), compile=False)
