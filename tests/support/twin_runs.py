"""The generated twin run shared by the integration and browser tests (one per test session)."""

from __future__ import annotations

from pathlib import Path

import pytest

from sim.generate import generate
from sim.scenario import load_scenario
from tests.sim_run import SHORT_RUN_S, SHORT_RUN_SEED


@pytest.fixture(scope="session")
def short_demo_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 90 s ``demo`` run as ``forgetrace sim generate`` writes it, calibrated site included."""
    run = tmp_path_factory.mktemp("twin") / f"demo-{SHORT_RUN_SEED}"
    generate(load_scenario("demo"), SHORT_RUN_SEED, SHORT_RUN_S, run, workers=1)
    return run
