"""Fixtures shared by the integration tests that run perception on a generated twin run (the
run itself, ``short_demo_run``, is ``tests.support.twin_runs``'s: the browser tests use it too)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from training.activity_model import ActivityNet, ActivityNetConfig
from training.activity_train import export_activity_onnx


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
