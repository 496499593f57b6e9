"""Labelling the pipeline's own proposals from the truth, and scoring clips by how they were cut
(``training.pipeline_clips``, ``training.activity_train.score``)."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest

from training.activity_data import ActivityDataError, ClipRecord
from training.activity_train import score
from training.pipeline_clips import (
    Handling,
    _Unclassified,
    extract_pipeline_clips,
    label_of,
    true_handlings,
)
from workers.activity import LABELS
from workers.pipeline import reach_in_decision
from workers.proposal import Proposal

T0 = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)


def at(seconds: float) -> datetime:
    return T0 + timedelta(seconds=seconds)


def stand(crane: str, start: float, end: float) -> Proposal:
    return Proposal(crane, at(start), at(end), ())


def test_a_stand_holding_one_true_handling_takes_its_label() -> None:
    grasp = Handling("crane-1", "grasp", at(30))
    assert label_of(stand("crane-1", 10, 50), [grasp]) == grasp


def test_a_stand_with_no_handling_of_its_own_crane_is_none() -> None:
    other_crane = Handling("crane-2", "grasp", at(30))
    later = Handling("crane-1", "release", at(90))
    assert label_of(stand("crane-1", 10, 50), [other_crane, later]) == "none"


def test_a_handling_one_frame_outside_the_stand_still_counts() -> None:
    release = Handling("crane-1", "release", at(51))
    assert label_of(stand("crane-1", 10, 50), [release]) == release
    assert label_of(stand("crane-1", 10, 48), [release]) == "none"


def test_a_stand_bridging_a_grasp_and_a_release_has_no_label() -> None:
    both = [Handling("crane-1", "grasp", at(20)), Handling("crane-1", "release", at(40))]
    assert label_of(stand("crane-1", 10, 50), both) is None


def record(source: str, camera: str, label: str) -> ClipRecord:
    start = "2024-10-01T06:00:00.000Z"
    return ClipRecord("paper-1", "crane-1", camera, label, start, start, None, 4, (), source)


def test_clips_of_one_interval_cut_two_ways_are_scored_apart() -> None:
    records = [
        record("truth", "c1", "grasp"),
        record("truth", "c2", "grasp"),
        record("pipeline", "c1", "grasp"),
    ]
    # grasp, release, none: the truth views agree on grasp, the pipeline's view says none
    probabilities = np.array([[0.9, 0.05, 0.05], [0.6, 0.3, 0.1], [0.1, 0.1, 0.8]])
    figures = score(probabilities, records).to_json()
    assert figures["intervals"]["count"] == 2
    assert figures["intervals"]["overall"] == 0.5
    assert figures["by_source"]["truth"]["intervals"]["overall"] == 1.0
    assert figures["by_source"]["pipeline"]["intervals"]["overall"] == 0.0
    assert "by_source" not in score(probabilities[:2], records[:2]).to_json()


def test_a_run_without_videos_or_readable_truth_is_named(tmp_path: Path) -> None:
    run = tmp_path / "paper-9"
    (run / "truth").mkdir(parents=True)
    with pytest.raises(ActivityDataError, match=r"paper-9/cameras: no camera videos"):
        list(extract_pipeline_clips(run, Path("models/pose.onnx")))
    (run / "truth" / "events.jsonl").write_text('{"type": "Grasp"}\n', encoding="utf-8")
    with pytest.raises(ActivityDataError, match=r"events\.jsonl: cannot read the true events"):
        true_handlings(run)


def test_the_stand_in_classifier_answers_every_primitive_so_a_reach_in_can_be_cut() -> None:
    # The pipeline decides a reach-in before the crane's first primitive from the likelier
    # handling; the cut's stand-in classifier must answer that question as a real one would.
    said = _Unclassified().classify([np.zeros((16, 64, 64, 3), np.uint8)] * 2)
    assert set(said.probabilities) == set(LABELS)
    assert all(set(view) == set(LABELS) for view in said.views)
    decision = reach_in_decision(None, said)
    assert decision is not None
    assert decision.activity in ("grasp", "release")
    assert decision.confidence == 0.0
