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


GRASP_RUN_S = 240.0
"""Long enough for the ``demo`` seed's first handling: crane-1 takes WP1 up at 2 min 32 s and
carries it on (the shipped models see that grasp: ``tests/e2e/test_twin_fed.py``)."""


@pytest.fixture(scope="session")
def demo_run_with_a_grasp(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The ``demo`` run of ``short_demo_run``'s seed, played on to its first grasp and beyond."""
    run = tmp_path_factory.mktemp("twin") / f"demo-{SHORT_RUN_SEED}-grasp"
    generate(load_scenario("demo"), SHORT_RUN_SEED, GRASP_RUN_S, run, workers=1)
    return run
