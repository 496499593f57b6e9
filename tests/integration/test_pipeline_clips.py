"""The activity classifier's training clips as the live pipeline cuts them, on a real run.

``training.pipeline_clips`` runs the shipped pose model, SORT, the localizer and the proposal
rule over ``demo_run_with_a_grasp`` (the ``demo`` seed played on past crane-1's first grasp).
Its clips must be the ones the pipeline classifies, frame for frame and view for view, only cut
wider so training can jitter the window; they must be labelled from the truth; and
``forgetrace train activity-data`` must name a pose model that is not there.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from backend.cli.main import main
from backend.domain.timestamps import parse_time
from backend.sites import load_site
from training.activity_data import ViewClip, export_activity_dataset, read_clips
from training.pipeline_clips import extract_pipeline_clips, true_handlings
from workers.activity import ActivityDecision
from workers.clips import CLIP_FRAMES, CLIP_SIZE, STORED_SIZE, centre_window
from workers.perception import FrontEnd, pipeline_estimator
from workers.pipeline import SitePipeline
from workers.replay import replay_videos
from workers.sinks import CollectingSink

POSE_MODEL = Path("models/pose.onnx")


@pytest.fixture(scope="module")
def clips(demo_run_with_a_grasp: Path) -> list[ViewClip]:
    return list(extract_pipeline_clips(demo_run_with_a_grasp, POSE_MODEL))


class Recorder:
    """Keeps what the pipeline hands its classifier."""

    def __init__(self) -> None:
        self.calls: list[list[NDArray[np.uint8]]] = []

    def classify(self, views: Sequence[NDArray[np.uint8]]) -> ActivityDecision:
        self.calls.append([np.array(v) for v in views])
        return ActivityDecision("none", 1.0, {"none": 1.0}, tuple({"none": 1.0} for _ in views))


def test_the_true_grasp_is_among_the_clips_labelled_from_the_truth(
    clips: list[ViewClip], demo_run_with_a_grasp: Path
) -> None:
    grasps = [h for h in true_handlings(demo_run_with_a_grasp) if h.activity == "grasp"]
    assert grasps, "the run has a grasp"
    labelled = [c.record for c in clips if c.record.label == "grasp"]
    assert labelled, "the pipeline proposed the true grasp"
    for record in labelled:
        when = parse_time(record.handling_time or "")
        assert any(h.crane == record.crane and h.time == when for h in grasps)
        assert parse_time(record.start) <= when <= parse_time(record.end)
    assert all(c.record.source == "pipeline" for c in clips)
    assert all(c.record.handling_time is None for c in clips if c.record.label == "none")


def test_the_clips_are_what_the_pipeline_classifies_cut_wider(
    clips: list[ViewClip], demo_run_with_a_grasp: Path
) -> None:
    site = load_site(demo_run_with_a_grasp / "site.yaml")
    recorder = Recorder()
    pipeline = SitePipeline(
        site,
        FrontEnd(site, pipeline_estimator(POSE_MODEL, 1)),
        recorder,
        CollectingSink(),
        keep_evidence=False,
    )
    videos = sorted((demo_run_with_a_grasp / "cameras").glob("*.mp4"))
    replay_videos(videos, 1.0 / site.cameras[0].fps, pipeline)
    classified = [view for call in recorder.calls for view in call]
    assert len(classified) == len(clips) > 0
    for clip, seen in zip(clips, classified, strict=True):
        assert clip.crops.shape == (CLIP_FRAMES, STORED_SIZE, STORED_SIZE, 3)
        assert seen.shape == (CLIP_FRAMES, CLIP_SIZE, CLIP_SIZE, 3)
        # the same window, resampled on a grid 8 px wider each side: at most rounding apart
        difference = np.abs(centre_window(clip.crops).astype(int) - seen.astype(int))
        assert difference.max() <= 2


def test_the_matched_keypoints_lie_in_their_crops(clips: list[ViewClip]) -> None:
    seen = np.concatenate([c.keypoints for c in clips])
    visible = seen[..., 2] > 0
    assert visible.any()
    xy = seen[..., :2][visible]
    assert np.all((xy >= 0) & (xy <= STORED_SIZE))


def test_a_missing_pose_model_is_named(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], demo_run_with_a_grasp: Path
) -> None:
    code = main(
        [
            "train",
            "activity-data",
            "--out",
            str(tmp_path / "clips"),
            "--reuse",
            str(demo_run_with_a_grasp),
            "--pipeline-clips",
            str(tmp_path / "nowhere.onnx"),
        ]
    )
    assert code == 2
    assert "nowhere.onnx: no such pose model" in capsys.readouterr().err
    assert not (tmp_path / "clips" / "dataset.json").exists()


def test_a_runs_pipeline_clips_go_to_its_split_in_their_own_shard_and_are_scored_apart(
    clips: list[ViewClip],
    demo_run_with_a_grasp: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    summary = export_activity_dataset(
        {"demo-3": demo_run_with_a_grasp}, tmp_path, {"demo-3": "test"}, None, lambda _: clips
    )
    assert summary["runs"] == {"demo-3": "test", "pipeline-demo-3": "test"}
    test = read_clips(tmp_path, "test")
    assert sorted({r.source for r in test.records}) == ["pipeline", "truth"]
    assert sum(r.source == "pipeline" for r in test.records) == len(clips)
    assert main(["train", "activity-eval", "--data", str(tmp_path)]) == 0
    rows = capsys.readouterr().out.splitlines()
    assert any(row.startswith("activity.onnx (test)") for row in rows)
    assert any(row.strip().startswith("pipeline clips") for row in rows)
    assert any(row.strip().startswith("truth clips") for row in rows)
