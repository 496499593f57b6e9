"""The shipped pose model, SORT and the floor localization on a twin day no model saw (issue 4).

One short ``demo`` day with seed 1002 (the training days are seeds 101-116), generated with its
calibrated site, then ``forgetrace sim localize`` and ``forgetrace train pose-eval`` over it.
The bounds are floors that today's model clears on this day (see ``models/pose.md``), so a
worse model or a broken pipeline fails here. The doors and the localization meet issue 4's
targets (box and keypoint mAP 0.95; xy median under 150 mm, mean under 250 mm; no identity
swap): `forgetrace sim localize` on this day prints a median xy of 90 mm and a mean of 131 mm
for the model of 2026-12-18, and for its 37 single-view positions (one role's views, the height
held) a median of 44 mm. The crane boxes do not meet theirs yet.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from backend.cli.main import main
from sim.generate import generate
from sim.scenario import load_scenario

MODEL = Path(__file__).resolve().parents[2] / "models" / "pose.onnx"
SEED = 1002
DURATION_S = 240.0


@pytest.fixture(scope="module")
def unseen_day(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("unseen") / f"demo-{SEED}"
    generate(load_scenario("demo"), SEED, DURATION_S, run, workers=1)
    return run


def run_json(argv: list[str], capsys: pytest.CaptureFixture[str]) -> dict[str, object]:
    assert main(argv) == 0
    report: dict[str, object] = json.loads(capsys.readouterr().out)
    return report


def test_cranes_are_placed_within_todays_floor_without_swaps(
    unseen_day: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    report = run_json(["sim", "localize", str(unseen_day), "--model", str(MODEL), "--json"], capsys)
    assert report["floor_model"] == "projective"
    assert report["steps"] == DURATION_S
    assert isinstance(report["both_roles_frames"], int)
    assert report["both_roles_frames"] >= 30
    # A crane coming into view is reported once its SORT track is confirmed, a few frames
    # after a camera first shows it: on this day crane-2 comes back into c3's view at 194 s
    # and c1's at 196 s, and has its first position at 198 s (41 of the 43 frames reported).
    reported = report["reported_frames"]
    assert isinstance(reported, int)
    assert reported >= 0.9 * report["both_roles_frames"]
    xy = report["xy_error_mm"]
    z = report["z_error_mm"]
    assert isinstance(xy, dict)
    assert isinstance(z, dict)
    assert xy["median"] < 150
    assert xy["mean"] < 250
    assert z["median"] < 300
    single = report["single_view"]
    assert isinstance(single, dict)
    assert single["positions"] >= 20
    assert single["xy_error_mm"]["median"] < 300
    assert report["identity_errors"] == 0
    throughput = report["throughput"]
    assert isinstance(throughput, dict)
    assert throughput["realtime_factor"] > 0


def test_the_pose_model_finds_cranes_and_doors_on_the_unseen_day(
    unseen_day: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["train", "pose-eval", "--model", str(MODEL), str(unseen_day), "--every-nth", "4"]
    report = run_json([*argv, "--json", "--quiet"], capsys)
    classes = report["classes"]
    assert isinstance(classes, dict)
    for name, floor in (("door", 0.95), ("crane", 0.5)):
        assert classes[name]["instances"] > 0
        assert classes[name]["box_map50"] >= floor, name
        assert classes[name]["keypoint_map50"] >= floor, name


def test_a_run_without_its_site_file_is_refused_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "cameras").mkdir()
    assert main(["sim", "localize", str(tmp_path), "--model", str(MODEL)]) == 2
    assert str(tmp_path / "site.yaml") in capsys.readouterr().err


def test_a_missing_model_is_refused_naming_it(
    unseen_day: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "absent.onnx"
    assert main(["sim", "localize", str(unseen_day), "--model", str(missing)]) == 2
    assert str(missing) in capsys.readouterr().err
