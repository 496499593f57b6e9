"""Pose metrics (``training.pose_metrics``) and the evaluation over twin runs
(``training.pose_eval``), specified on hand-built frames with answers worked out by hand.

Most frames hold one crane with box (100, 100, 200, 150), 100 x 50 px: its OKS area is
100 * 50 * 0.53 = 2650 px^2 and, with the crane's sigma 1/3, a keypoint d px off scores
exp(-d^2 / ((2/3)^2 * 2650 * 2)). COCO's AP averages the precision envelope at the 101 recalls
0, 0.01, ..., 1.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import ArrayLike
from onnx import TensorProto, helper, numpy_helper

from backend.cli.main import build_parser
from sim.annotate import Annotation, Keypoint, frame_record
from sim.effects import FrameStatus
from sim.video import VideoWriter
from training.pose_eval import PAPER_MAP50, command, evaluate_pose
from training.pose_metrics import (
    FrameTruth,
    PoseMetrics,
    average_precision,
    box_iou,
    greedy_match,
    object_keypoint_similarity,
)
from workers.detections import CRANE, DOOR, Detections

CRANE_BOX = (100.0, 100.0, 200.0, 150.0)
CRANE_POINTS = ((150.0, 110.0), (120.0, 145.0), (180.0, 145.0))
DOOR_BOX = (300.0, 50.0, 400.0, 250.0)
DOOR_POINTS = ((300.0, 250.0), (400.0, 250.0))
CRANE_AREA = 100 * 50 * 0.53


def crane_keypoint_score(d_px: float) -> float:
    """One crane keypoint's term of OKS at distance ``d_px`` (module docstring)."""
    return math.exp(-(d_px**2) / ((2 / 3) ** 2 * CRANE_AREA * 2))


TruthSpec = tuple[int, Sequence[float], Sequence[tuple[float, float, int]]]
"""(class, box, [(x, y, v), ...]): one ground truth object."""
PredictionSpec = tuple[int, Sequence[float], float, Sequence[tuple[float, float]]]
"""(class, box, score, [(x, y), ...]): one prediction."""


def truth(*objects: TruthSpec) -> FrameTruth:
    """Ground truth from (class, box, [(x, y, v), ...]) per object, padded to three slots."""
    if not objects:
        return FrameTruth.empty()
    keypoints = np.zeros((len(objects), 3, 3))
    for i, (_, _, points) in enumerate(objects):
        keypoints[i, : len(points)] = points
    return FrameTruth(
        np.array([o[0] for o in objects]), np.array([o[1] for o in objects]), keypoints
    )


def predictions(*objects: PredictionSpec) -> Detections:
    """Detections from (class, box, score, [(x, y), ...]) per object, keypoint confidence 1."""
    if not objects:
        return Detections.empty()
    keypoints = np.zeros((len(objects), 3, 3))
    for i, (_, _, _, points) in enumerate(objects):
        keypoints[i, : len(points), :2] = points
        keypoints[i, : len(points), 2] = 1.0
    return Detections(
        np.array([o[0] for o in objects], dtype=np.int64),
        np.array([o[1] for o in objects], dtype=np.float64),
        np.array([o[2] for o in objects]),
        keypoints,
    )


def crane_truth(visibility: Sequence[int] = (2, 2, 2)) -> TruthSpec:
    points = [(x, y, v) for (x, y), v in zip(CRANE_POINTS, visibility, strict=True)]
    return (CRANE, CRANE_BOX, points)


def door_truth() -> TruthSpec:
    return (DOOR, DOOR_BOX, [(x, y, 2) for x, y in DOOR_POINTS])


def crane_at(
    score: float, shift: tuple[float, float] = (0.0, 0.0), points: ArrayLike = CRANE_POINTS
) -> PredictionSpec:
    """A crane prediction on the ground truth box, moved by ``shift`` px (box and keypoints)."""
    dx, dy = shift
    x0, y0, x1, y1 = CRANE_BOX
    moved = [(x + dx, y + dy) for x, y in np.asarray(points).tolist()]
    return (CRANE, (x0 + dx, y0 + dy, x1 + dx, y1 + dy), score, moved)


def far_crane(score: float) -> PredictionSpec:
    """A crane prediction where there is nothing: a false positive for both metrics."""
    return crane_at(score, shift=(500.0, 500.0))


# --- box IoU, OKS, matching, AP ------------------------------------------------------------------


def test_box_iou_of_boxes_overlapping_by_half_their_width_is_one_third() -> None:
    iou = box_iou([(0, 0, 10, 10)], [(5, 0, 15, 10), (20, 20, 30, 30), (0, 0, 10, 10)])
    np.testing.assert_allclose(iou, [[1 / 3, 0.0, 1.0]])
    assert box_iou(np.zeros((0, 4)), [(0, 0, 1, 1)]).shape == (0, 1)


def test_oks_of_exact_keypoints_is_one() -> None:
    t = truth(crane_truth())
    oks = object_keypoint_similarity(
        predictions(crane_at(0.9)).keypoints, t.keypoints, t.boxes_xyxy, 1 / 3
    )
    assert oks[0, 0] == pytest.approx(1.0)


def test_oks_of_one_keypoint_ten_pixels_off_is_ultralytics_value() -> None:
    t = truth(crane_truth())
    moved = [CRANE_POINTS[0], (CRANE_POINTS[1][0] + 6, CRANE_POINTS[1][1] + 8), CRANE_POINTS[2]]
    p = predictions(crane_at(0.9, points=moved))
    oks = object_keypoint_similarity(p.keypoints, t.keypoints, t.boxes_xyxy, 1 / 3)
    expected = (1 + crane_keypoint_score(10.0) + 1) / 3
    assert oks[0, 0] == pytest.approx(expected)
    assert expected == pytest.approx(0.986145, abs=1e-6)  # e = 100 / 2355.6 = 0.04245


def test_oks_counts_a_hidden_keypoint_and_ignores_one_out_of_the_frame() -> None:
    moved = [CRANE_POINTS[0], CRANE_POINTS[1], (CRANE_POINTS[2][0] + 30, CRANE_POINTS[2][1])]
    p = predictions(crane_at(0.9, points=moved)).keypoints
    hidden = truth(crane_truth((2, 2, 1)))
    outside = truth(crane_truth((2, 2, 0)))
    oks_hidden = object_keypoint_similarity(p, hidden.keypoints, hidden.boxes_xyxy, 1 / 3)
    oks_outside = object_keypoint_similarity(p, outside.keypoints, outside.boxes_xyxy, 1 / 3)
    assert oks_hidden[0, 0] == pytest.approx((2 + crane_keypoint_score(30.0)) / 3)
    assert oks_outside[0, 0] == pytest.approx(1.0)  # the mean over the two labelled ones


def test_door_oks_uses_its_own_two_keypoints_sigma() -> None:
    t = truth(door_truth())
    moved = [(DOOR_POINTS[0][0] + 20, DOOR_POINTS[0][1]), DOOR_POINTS[1]]
    p = predictions((DOOR, DOOR_BOX, 0.9, moved))
    metrics = PoseMetrics()
    oks = object_keypoint_similarity(p.keypoints, t.keypoints, t.boxes_xyxy, metrics.sigmas[DOOR])
    area = 100 * 200 * 0.53
    assert oks[0, 0] == pytest.approx((math.exp(-400 / (1.0**2 * area * 2)) + 1) / 2)


def test_greedy_matching_goes_by_score_and_takes_each_ground_truth_once() -> None:
    similarity = np.array([[0.6, 0.0], [0.9, 0.7], [0.8, 0.0]])
    # the best-scored prediction (1) takes truth 0, its best; 2 then finds truth 0 taken
    assert greedy_match([0.5, 0.9, 0.7], similarity, 0.5).tolist() == [-1, 0, -1]
    assert greedy_match([0.9, 0.5, 0.7], similarity, 0.5).tolist() == [0, 1, -1]


def test_ap_of_all_true_positives_is_one() -> None:
    assert average_precision([0.9, 0.8, 0.3], [True, True, True], 3) == pytest.approx(1.0)


def test_ap_with_a_false_positive_above_two_true_positives_is_two_thirds() -> None:
    # ranks FP, TP, TP: precision 0, 1/2, 2/3 at recall 0, 1/2, 1; envelope 2/3 everywhere
    assert average_precision([0.9, 0.8, 0.7], [False, True, True], 2) == pytest.approx(2 / 3)


def test_ap_with_half_the_ground_truth_missed_counts_51_of_101_recall_points() -> None:
    assert average_precision([0.9], [True], 2) == pytest.approx(51 / 101)


def test_ap_is_undefined_without_ground_truth_and_zero_without_predictions() -> None:
    assert average_precision([0.9], [False], 0) is None
    assert average_precision([], [], 3) == 0.0


# --- the accumulator -----------------------------------------------------------------------------


def test_perfect_predictions_score_one_everywhere() -> None:
    metrics = PoseMetrics()
    for _ in range(3):
        metrics.add(
            predictions(crane_at(0.9), (DOOR, DOOR_BOX, 0.8, DOOR_POINTS)),
            truth(crane_truth(), door_truth()),
        )
    for row in metrics.summary():
        assert row.box_ap50 == pytest.approx(1.0)
        assert row.keypoint_ap50 == pytest.approx(1.0)
        assert (row.precision, row.recall) == (1.0, 1.0)
        assert (row.images, row.instances, row.predictions) == (3, 3, 3)
    assert metrics.frames == 3


def test_a_false_positive_scored_above_all_true_positives() -> None:
    metrics = PoseMetrics()
    metrics.add(predictions(far_crane(0.95), crane_at(0.9)), truth(crane_truth()))
    metrics.add(predictions(crane_at(0.8)), truth(crane_truth()))
    crane = metrics.class_metrics(CRANE)
    assert crane.box_ap50 == pytest.approx(2 / 3)
    assert crane.keypoint_ap50 == pytest.approx(2 / 3)
    assert crane.precision == pytest.approx(2 / 3)
    assert crane.recall == 1.0


def test_a_missed_ground_truth_lowers_recall() -> None:
    metrics = PoseMetrics()
    metrics.add(predictions(crane_at(0.9)), truth(crane_truth()))
    metrics.add(predictions(), truth(crane_truth()))
    crane = metrics.class_metrics(CRANE)
    assert (crane.precision, crane.recall) == (1.0, 0.5)
    assert crane.box_ap50 == pytest.approx(51 / 101)
    assert (crane.images, crane.instances, crane.predictions) == (2, 2, 1)


def test_a_duplicate_detection_is_a_false_positive() -> None:
    metrics = PoseMetrics()
    metrics.add(predictions(crane_at(0.9), crane_at(0.6, shift=(2, 0))), truth(crane_truth()))
    crane = metrics.class_metrics(CRANE)
    assert crane.precision == 0.5
    assert crane.box_ap50 == pytest.approx(1.0)  # the TP ranks first: full recall at precision 1


def test_a_box_below_iou_half_does_not_match() -> None:
    metrics = PoseMetrics()
    metrics.add(predictions(crane_at(0.9, shift=(50, 0))), truth(crane_truth()))  # IoU 1/3
    assert metrics.class_metrics(CRANE).box_ap50 == 0.0


def test_classes_never_match_each_other() -> None:
    metrics = PoseMetrics()
    metrics.add(predictions((DOOR, CRANE_BOX, 0.9, CRANE_POINTS[:2])), truth(crane_truth()))
    crane, door = metrics.summary()
    assert (crane.box_ap50, crane.recall, crane.precision) == (0.0, 0.0, None)
    assert (door.box_ap50, door.recall, door.precision) == (None, None, 0.0)


def test_right_box_wrong_keypoints_is_a_box_hit_but_a_keypoint_miss() -> None:
    lowered = [(x, y + 60.0) for x, y in CRANE_POINTS]  # OKS 0.22 (crane_keypoint_score(60))
    metrics = PoseMetrics()
    metrics.add(predictions(crane_at(0.9, points=lowered)), truth(crane_truth()))
    crane = metrics.class_metrics(CRANE)
    assert crane.box_ap50 == pytest.approx(1.0)
    assert crane.keypoint_ap50 == 0.0


def test_precision_and_recall_count_only_predictions_at_the_threshold_ap_counts_all() -> None:
    metrics = PoseMetrics()
    metrics.add(predictions(crane_at(0.9)), truth(crane_truth()))
    metrics.add(predictions(crane_at(0.1)), truth(crane_truth()))
    crane = metrics.class_metrics(CRANE, conf_threshold=0.25)
    assert (crane.precision, crane.recall, crane.predictions_at_threshold) == (1.0, 0.5, 1)
    assert crane.box_ap50 == pytest.approx(1.0)
    assert metrics.class_metrics(CRANE, conf_threshold=0.05).recall == 1.0


def test_ground_truth_without_labelled_keypoints_is_left_out_of_the_keypoint_metric() -> None:
    # Two cranes; the one whose keypoints are all out of the frame gets the higher-scored
    # prediction. Counted as a keypoint FP it would halve the keypoint AP; it is ignored.
    unlabelled_box = (400.0, 300.0, 500.0, 350.0)
    metrics = PoseMetrics()
    metrics.add(
        predictions(crane_at(0.8), (CRANE, unlabelled_box, 0.95, [(0, 0)] * 3)),
        truth(crane_truth(), (CRANE, unlabelled_box, [(0, 0, 0)] * 3)),
    )
    crane = metrics.class_metrics(CRANE)
    assert (crane.instances, crane.keypoint_instances) == (2, 1)
    assert crane.box_ap50 == pytest.approx(1.0)
    assert crane.keypoint_ap50 == pytest.approx(1.0)


def test_a_prediction_far_from_everything_is_still_a_keypoint_false_positive() -> None:
    metrics = PoseMetrics()
    metrics.add(
        predictions(crane_at(0.8), far_crane(0.95)),
        truth(crane_truth(), (CRANE, (400.0, 300.0, 500.0, 350.0), [(0, 0, 0)] * 3)),
    )
    assert metrics.class_metrics(CRANE).keypoint_ap50 == pytest.approx(0.5)


def test_a_cranes_arm_tips_are_an_unordered_pair_but_a_doors_edges_are_not() -> None:
    gripper, left, right = CRANE_POINTS
    metrics = PoseMetrics()
    metrics.add(predictions(crane_at(0.9, points=[gripper, right, left])), truth(crane_truth()))
    crane = metrics.class_metrics(CRANE)
    assert crane.keypoint_ap50 == pytest.approx(1.0)
    assert [e.median_px for e in crane.keypoint_errors] == [0.0, 0.0, 0.0]
    swapped_door = (DOOR, DOOR_BOX, 0.9, [DOOR_POINTS[1], DOOR_POINTS[0]])
    metrics.add(predictions(swapped_door), truth(door_truth()))
    door_errors = metrics.class_metrics(DOOR).keypoint_errors
    assert [e.median_px for e in door_errors[:2]] == [100.0, 100.0], "edges keep their sides"


def test_median_keypoint_error_per_slot_over_box_matched_cranes() -> None:
    metrics = PoseMetrics()
    for d in (1.0, 2.0, 9.0):  # every keypoint d px to the right; the box moves with them
        metrics.add(predictions(crane_at(0.9, shift=(d, 0))), truth(crane_truth((2, 1, 0))))
    metrics.add(predictions(far_crane(0.9)), truth())  # unmatched: no error recorded
    errors = metrics.class_metrics(CRANE).keypoint_errors
    assert [e.name for e in errors] == ["gripper_centre", "left_arm_tip", "right_arm_tip"]
    assert [(e.median_px, e.count) for e in errors] == [(2.0, 3), (2.0, 3), (None, 0)]


def test_box_recall_by_size_counts_each_object_by_its_boxs_narrow_side_at_any_score() -> None:
    thin = (CRANE, (10.0, 10.0, 16.0, 40.0), [(13.0, 12.0, 2)])  # 6 x 30 px: under 8
    square = (CRANE, (300.0, 300.0, 316.0, 316.0), [(308.0, 302.0, 2)])  # 16 px: 16-32
    metrics = PoseMetrics()
    # The thin crane's box is found, one pixel too wide on each side (IoU 6/8), at a score
    # below the P/R threshold; the 100 x 50 crane's box is missed by half its width.
    metrics.add(
        predictions(
            (CRANE, (9.0, 10.0, 17.0, 40.0), 0.05, [(13.0, 12.0)]),
            crane_at(0.9, shift=(50, 0)),
        ),
        truth(thin, crane_truth(), square),
    )
    metrics.add(predictions(), truth(thin))
    sizes = metrics.class_metrics(CRANE).box_recall_by_size
    assert [s.label for s in sizes] == ["under 8 px", "8-16 px", "16-32 px", "32 px or more"]
    assert [(s.instances, s.matched) for s in sizes] == [(2, 1), (0, 0), (1, 0), (1, 0)]
    assert [s.recall for s in sizes] == [0.5, None, 0.0, 0.0]


def test_empty_frames_count_as_images_but_not_per_class() -> None:
    metrics = PoseMetrics()
    metrics.add(predictions(), truth())
    crane = metrics.class_metrics(CRANE)
    assert metrics.frames == 1
    assert (crane.images, crane.box_ap50, crane.recall, crane.precision) == (0, None, None, None)


def test_frame_truth_from_annotations_clips_orders_by_name_and_drops_empty_boxes() -> None:
    annotations = [
        Annotation(
            "crane",
            "c1",
            (-10.0, 5.0, 50.0, 70.0),
            (
                Keypoint("right_arm_tip", 40.0, 60.0, 1),
                Keypoint("gripper_centre", 20.0, 10.0, 2),
                Keypoint("left_arm_tip", 900.0, 60.0, 0),
            ),
        ),
        Annotation("door", "d1", (10.0, 20.0, 60.0, 48.0), (Keypoint("left_edge", 10, 47, 2),)),
        Annotation("door", "d2", (64.0, 0.0, 90.0, 48.0), ()),  # entirely right of the frame
    ]
    t = FrameTruth.from_annotations(annotations, width_px=64, height_px=48)
    assert t.class_ids.tolist() == [CRANE, DOOR]
    np.testing.assert_allclose(t.boxes_xyxy, [(0, 5, 50, 48), (10, 20, 60, 48)])
    np.testing.assert_allclose(
        t.keypoints,
        [[(20, 10, 2), (0, 0, 0), (40, 48, 1)], [(10, 47, 2), (0, 0, 0), (0, 0, 0)]],
    )


def test_frame_truth_scores_crane_boxes_by_their_projection_or_when_asked_what_shows() -> None:
    tips = (Keypoint("gripper_centre", 20.0, 30.0, 2),)
    shown = Annotation("crane", "c1", (10.0, 5.0, 30.0, 40.0), tips, (12.0, 20.0, 30.0, 40.0))
    unseen = Annotation("crane", "c2", (40.0, 5.0, 50.0, 40.0), tips, None, True)
    projected = FrameTruth.from_annotations([shown, unseen], width_px=64, height_px=48)
    np.testing.assert_allclose(projected.boxes_xyxy, [(10, 5, 30, 40), (40, 5, 50, 40)])
    visible = FrameTruth.from_annotations([shown, unseen], 64, 48, boxes="visible")
    np.testing.assert_allclose(visible.boxes_xyxy, [(12, 20, 30, 40)])


# --- evaluation over a run -----------------------------------------------------------------------

START = datetime(2024, 3, 1, 8, 0, tzinfo=UTC)
RUN_WIDTH, RUN_HEIGHT = 64, 48
RUN_CRANE = Annotation(
    "crane",
    "c1",
    (10.0, 10.0, 30.0, 30.0),
    (
        Keypoint("gripper_centre", 20.0, 15.0, 2),
        Keypoint("left_arm_tip", 12.0, 28.0, 2),
        Keypoint("right_arm_tip", 28.0, 28.0, 1),
    ),
)
RUN_DOOR = Annotation(
    "door",
    "d1",
    (40.0, 20.0, 60.0, 46.0),
    (Keypoint("left_edge", 40.0, 46.0, 2), Keypoint("right_edge", 60.0, 46.0, 2)),
)
STATUSES: tuple[FrameStatus, ...] = ("ok", "dropped", "frozen", "ok")


def write_run(run_dir: Path, crane: Annotation = RUN_CRANE) -> Path:
    """A four-frame run of one 64 x 48 camera: ok, dropped, frozen, ok; a crane and a door in
    every frame. The frames are pure red (BGR 0, 0, 255, as OpenCV writes them)."""
    video = run_dir / "cameras" / "cam1.mp4"
    notes = run_dir / "truth" / "annotations" / "cam1.jsonl"
    notes.parent.mkdir(parents=True)
    red = np.zeros((RUN_HEIGHT, RUN_WIDTH, 3), np.uint8)
    red[..., 2] = 255
    lines = []
    with VideoWriter(video, RUN_WIDTH, RUN_HEIGHT, fps=1.0) as writer:
        for index, status in enumerate(STATUSES):
            time = START + timedelta(seconds=index)
            writer.write(red if status != "dropped" else red * 0, time, status)
            record = frame_record(index, time, status, (0.0, 0.0), [crane, RUN_DOOR])
            lines.append(json.dumps(record) + "\n")
    notes.write_text("".join(lines), encoding="utf-8")
    return run_dir


@dataclass
class RecordingEstimator:
    """Sees what the evaluation feeds a model; answers with the crane alone, exactly."""

    images: list[np.ndarray]

    def detect(self, image: ArrayLike) -> Detections:
        self.images.append(np.asarray(image))
        return Detections.from_annotations([RUN_CRANE], min_visibility=1)

    def detect_batch(self, images: Sequence[ArrayLike]) -> list[Detections]:
        return [self.detect(image) for image in images]


def test_evaluation_scores_the_ok_frames_in_rgb(tmp_path: Path) -> None:
    run = write_run(tmp_path / "day")
    estimator = RecordingEstimator([])
    evaluation = evaluate_pose(tmp_path / "unused.onnx", [run], estimator=estimator)
    assert evaluation.frames == 2
    assert evaluation.skipped_frames == {"dropped": 1, "frozen": 1}
    first = estimator.images[0]
    assert first.shape == (RUN_HEIGHT, RUN_WIDTH, 3)
    assert first[..., 0].mean() > 200 > first[..., 2].mean()  # red first: RGB, not BGR
    crane, door = evaluation.of_class("crane"), evaluation.of_class("door")
    assert (crane.box_ap50, crane.keypoint_ap50, crane.instances) == (1.0, 1.0, 2)
    assert (door.box_ap50, door.recall, door.instances) == (0.0, 0.0, 2)


def test_evaluation_samples_every_nth_frame_before_skipping(tmp_path: Path) -> None:
    run = write_run(tmp_path / "day")
    evaluation = evaluate_pose(
        tmp_path / "unused.onnx", [run], every_nth=2, estimator=RecordingEstimator([])
    )
    assert (evaluation.frames, evaluation.skipped_frames) == (1, {"dropped": 0, "frozen": 1})


def test_table_and_json_name_the_figures_and_the_paper(tmp_path: Path) -> None:
    run = write_run(tmp_path / "day")
    evaluation = evaluate_pose(tmp_path / "m.onnx", [run], estimator=RecordingEstimator([]))
    lines = evaluation.table().splitlines()
    assert lines[1].split() == [
        "class", "box", "P", "box", "R", "box", "mAP@0.5", "kpt", "mAP@0.5", "images",
        "instances", "paper", "mAP@0.5",
    ]  # fmt: skip
    assert lines[2].split() == ["crane", "1.000", "1.000", "1.000", "1.000", "2", "2", "0.988"]
    assert lines[3].split() == ["door", "-", "0.000", "0.000", "0.000", "2", "2", "0.995"]
    assert "gripper_centre 0.0 px (n=2)" in evaluation.table()
    assert lines[-2].startswith("crane box recall at any score, by the box's narrow side: ")
    assert lines[-1].startswith("door box recall at any score, by the box's narrow side: ")
    report = json.loads(json.dumps(evaluation.to_json()))
    assert report["classes"]["crane"]["box_map50"] == 1.0
    crane_sizes = report["classes"]["crane"]["box_recall_by_size"]
    assert sum(s["instances"] for s in crane_sizes) == 2
    assert sum(s["matched"] for s in crane_sizes) == 2
    assert report["classes"]["door"]["precision"] is None
    assert report["paper_map50"] == PAPER_MAP50
    assert report["runs"] == [str(run)]


def test_scored_against_visible_boxes_a_whole_assembly_box_misses_a_crane_half_hidden(
    tmp_path: Path,
) -> None:
    half_hidden = replace(RUN_CRANE, visible_box_px=(10.0, 22.0, 30.0, 30.0))
    run = write_run(tmp_path / "day", crane=half_hidden)
    projected = evaluate_pose(tmp_path / "m.onnx", [run], estimator=RecordingEstimator([]))
    visible = evaluate_pose(
        tmp_path / "m.onnx", [run], estimator=RecordingEstimator([]), boxes="visible"
    )
    # the estimator answers with the whole box (10, 10)-(30, 30): IoU 0.4 with the visible part
    assert projected.of_class("crane").box_ap50 == 1.0
    assert visible.of_class("crane").box_ap50 == 0.0
    assert (projected.to_json()["boxes"], visible.to_json()["boxes"]) == ("projected", "visible")
    assert parse(["--boxes", "visible", str(run)]).boxes == "visible"
    assert parse([str(run)]).boxes == "projected"


def parse(argv: list[str]) -> argparse.Namespace:
    """The arguments as ``forgetrace train pose-eval`` parses them."""
    return build_parser().parse_args(["train", "pose-eval", *argv])


def test_command_refuses_a_run_that_is_not_one_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model = tmp_path / "m.onnx"
    model.write_bytes(b"")
    assert command(parse(["--model", str(model), str(tmp_path / "nowhere")])) == 2
    assert f"{tmp_path / 'nowhere'}: no cameras/*.mp4" in capsys.readouterr().err


def test_command_refuses_a_missing_model_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = write_run(tmp_path / "day")
    assert command(parse(["--model", str(tmp_path / "absent.onnx"), str(run), "--quiet"])) == 2
    assert f"pose model {tmp_path / 'absent.onnx'}: no such file" in capsys.readouterr().err


def constant_model(path: Path, output: np.ndarray) -> Path:
    """An ONNX pose model on a fixed 64 x 64 input whose output is ``output`` whatever it sees
    (``output + 0 * mean(images)``, so the graph reads its input)."""
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["mean"], axes=[1, 2, 3], keepdims=1),
        helper.make_node("Reshape", ["mean", "shape"], ["mean3"]),
        helper.make_node("Mul", ["mean3", "zero"], ["nothing"]),
        helper.make_node("Add", ["nothing", "table"], ["output0"]),
    ]
    graph = helper.make_graph(
        nodes,
        "constant_pose",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, 64, 64])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(output.shape))],
        [
            numpy_helper.from_array(np.array([-1, 1, 1], dtype=np.int64), "shape"),
            numpy_helper.from_array(np.array(0.0, dtype=np.float32), "zero"),
            numpy_helper.from_array(output.astype(np.float32), "table"),
        ],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    path.write_bytes(model.SerializeToString())
    return path


def test_command_runs_the_onnx_estimator_end_to_end(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Ultralytics layout, 64 x 64 input: 4 + 2 classes + 3 x 3 keypoints = 15 channels over
    # 64 + 16 + 4 = 84 anchors. The 64 x 48 frame is letterboxed unscaled, 8 px down, so one
    # anchor placed on the run's crane 8 px lower is the crane exactly; every other scores 0.
    output = np.zeros((1, 15, 84))
    output[0, :, 0] = [20, 28, 20, 20, 0.9, 0.0, 20, 23, 0.9, 12, 36, 0.9, 28, 36, 0.9]
    model = constant_model(tmp_path / "constant.onnx", output)
    run = write_run(tmp_path / "day")
    assert command(parse(["--model", str(model), str(run), "--json", "--quiet"])) == 0
    report = json.loads(capsys.readouterr().out)
    crane, door = report["classes"]["crane"], report["classes"]["door"]
    assert (crane["box_map50"], crane["keypoint_map50"], crane["precision"]) == (1.0, 1.0, 1.0)
    assert (door["box_map50"], door["recall"], door["predictions"]) == (0.0, 0.0, 0)
    assert report["frames"] == 2
