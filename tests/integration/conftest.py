"""Fixtures shared by the integration tests that run perception on a generated twin run."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from sim.generate import generate
from sim.scenario import load_scenario
from tests.sim_run import SHORT_RUN_S, SHORT_RUN_SEED
from training.activity_model import ActivityNet, ActivityNetConfig
from training.activity_train import export_activity_onnx


@pytest.fixture(scope="session")
def short_demo_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 90 s ``demo`` run as ``forgetrace sim generate`` writes it, calibrated site included."""
    run = tmp_path_factory.mktemp("twin") / f"demo-{SHORT_RUN_SEED}"
    generate(load_scenario("demo"), SHORT_RUN_SEED, SHORT_RUN_S, run, workers=1)
    return run


@pytest.fixture(scope="session")
def grasping_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny classifier that calls every clip a grasp (fused probability about 0.91): for tests
    of what happens to a decision, not of accuracy."""
    torch.manual_seed(0)
    net = ActivityNet(ActivityNetConfig(variant="plain", widths=(8, 8, 8, 8), stem=8)).eval()
    with torch.no_grad():
        net.classify.weight.zero_()
        net.classify.bias.copy_(torch.tensor([3.0, 0.0, 0.0]))
    path = tmp_path_factory.mktemp("models") / "activity.onnx"
    export_activity_onnx(net, path)
    return path
