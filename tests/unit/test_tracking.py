"""Per-camera tracking (SORT, issue 4 item 2) and the detections type it reads."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from sim.annotate import Annotation, Keypoint
from workers.detections import CRANE, DOOR, Detections, DetectionsError
from workers.tracking import (
    KalmanBoxFilter,
    SortTracker,
    hinge_point,
    iou_matrix,
    linear_assignment,
    representative_point,
)

# --- the Hungarian algorithm ---------------------------------------------------------------


def brute_force_minimum(cost: np.ndarray) -> float:
    rows, cols = cost.shape
    if rows == 0 or cols == 0:
        return 0.0
    if rows <= cols:
        return min(
            float(sum(cost[r, c] for r, c in enumerate(chosen)))
            for chosen in itertools.permutations(range(cols), rows)
        )
    return brute_force_minimum(cost.T)


@settings(max_examples=300, deadline=None)
@given(
    st.tuples(st.integers(0, 5), st.integers(0, 5)).flatmap(
        lambda shape: arrays(
            np.float64, shape, elements=st.floats(-100, 100, allow_nan=False, width=32)
        )
    )
)
def test_hungarian_assignment_is_as_cheap_as_brute_force(cost: np.ndarray) -> None:
    rows, cols = linear_assignment(cost)
    assert len(rows) == len(cols) == min(cost.shape)
    assert len(set(rows.tolist())) == len(rows)
    assert len(set(cols.tolist())) == len(cols)
    assert list(rows) == sorted(rows)
    assert cost[rows, cols].sum() == pytest.approx(brute_force_minimum(cost), abs=1e-6)


@pytest.mark.parametrize(
    ("cost", "expected"),
    [
        (np.zeros((0, 3)), []),
        (np.array([[5.0]]), [(0, 0)]),
        (np.array([[4.0, 1.0, 3.0], [2.0, 0.0, 5.0], [3.0, 2.0, 2.0]]), [(0, 1), (1, 0), (2, 2)]),
        (np.array([[1.0, 2.0], [0.0, 9.0], [5.0, 0.5]]), [(1, 0), (2, 1)]),  # more rows
    ],
)
def test_hungarian_assignment_table(cost: np.ndarray, expected: list[tuple[int, int]]) -> None:
    rows, cols = linear_assignment(cost)
    assert list(zip(rows.tolist(), cols.tolist(), strict=True)) == expected


def test_hungarian_assignment_refuses_infinite_costs() -> None:
    with pytest.raises(ValueError, match="finite"):
        linear_assignment(np.array([[1.0, np.inf]]))


@pytest.mark.parametrize(
    ("a", "b", "expected"),
    [
        ([[0, 0, 10, 10]], [[0, 0, 10, 10]], 1.0),
        ([[0, 0, 10, 10]], [[20, 20, 30, 30]], 0.0),
        ([[0, 0, 10, 10]], [[5, 0, 15, 10]], 1 / 3),
        ([[0, 0, 10, 10]], [[0, 0, 0, 0]], 0.0),
    ],
)
def test_iou(a: list[list[float]], b: list[list[float]], expected: float) -> None:
    assert iou_matrix(a, b)[0, 0] == pytest.approx(expected)


def test_iou_of_no_boxes_is_an_empty_matrix() -> None:
    assert iou_matrix(np.zeros((0, 4)), [[0, 0, 1, 1]]).shape == (0, 1)


# --- detections ----------------------------------------------------------------------------


def detections(
    boxes: list[tuple[float, float, float, float]],
    truth: list[str] | None = None,
    class_ids: list[int] | None = None,
) -> Detections:
    """Crane detections (by default) whose arm tips sit at the bottom corners of each box."""
    count = len(boxes)
    keypoints = np.zeros((count, 3, 3))
    for i, (x0, y0, x1, y1) in enumerate(boxes):
        keypoints[i] = [[(x0 + x1) / 2, y0 + 10, 1.0], [x0, y1, 1.0], [x1, y1, 1.0]]
    return Detections(
        np.array(class_ids if class_ids is not None else [CRANE] * count, dtype=np.int64),
        np.array(boxes, dtype=float).reshape(-1, 4),
        np.ones(count),
        keypoints,
        None if truth is None else tuple(truth),
    )


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"boxes_xyxy": np.zeros((2, 4))}, "boxes_xyxy must have shape"),
        ({"scores": np.ones(2)}, "scores must have shape"),
        ({"keypoints": np.zeros((1, 3, 2))}, "keypoints must have shape"),
        ({"boxes_xyxy": np.array([[10.0, 0.0, 5.0, 5.0]])}, "x0 <= x1"),
        ({"scores": np.array([1.5])}, r"\[0, 1\]"),
        ({"class_ids": np.array([7])}, "class_ids must be in"),
        ({"class_ids": np.array([0.0])}, "integers"),
        ({"boxes_xyxy": np.array([[0.0, 0.0, np.nan, 5.0]])}, "NaN"),
        ({"truth_ids": ("a", "b")}, "truth_ids"),
    ],
)
def test_detections_refuse_inconsistent_arrays(change: dict[str, object], message: str) -> None:
    valid = {
        "class_ids": np.array([CRANE]),
        "boxes_xyxy": np.array([[0.0, 0.0, 10.0, 20.0]]),
        "scores": np.array([0.9]),
        "keypoints": np.zeros((1, 3, 3)),
        "truth_ids": None,
    }
    with pytest.raises(DetectionsError, match=message):
        Detections(**{**valid, **change})  # type: ignore[arg-type]


def test_detections_are_immutable_copies() -> None:
    boxes = np.array([[0.0, 0.0, 10.0, 20.0]])
    found = Detections(np.array([CRANE]), boxes, np.array([1.0]), np.zeros((1, 3, 3)))
    boxes[0, 0] = 5.0
    assert found.boxes_xyxy[0, 0] == 0.0
    with pytest.raises(ValueError, match="read-only"):
        found.boxes_xyxy[0, 0] = 1.0


def test_empty_detections_and_selection() -> None:
    assert len(Detections.empty()) == 0
    found = detections([(0, 0, 10, 10), (20, 0, 30, 10)], ["a", "b"], [CRANE, DOOR])
    doors = found.of_class(DOOR)
    assert len(doors) == 1
    assert doors.truth_ids == ("b",)
    assert len(Detections.empty().of_class(CRANE)) == 0


def test_detections_from_the_twins_annotations_keep_only_visible_keypoints() -> None:
    crane = Annotation(
        "crane",
        "crane-1",
        (100.0, 50.0, 140.0, 160.0),
        (
            Keypoint("gripper_centre", 120.0, 60.0, 2),
            Keypoint("left_arm_tip", 110.0, 150.0, 1),  # hidden behind something
            Keypoint("right_arm_tip", 130.0, 150.0, 2),
        ),
    )
    door = Annotation(
        "door",
        "door-1",
        (0.0, 10.0, 60.0, 40.0),
        (Keypoint("left_edge", 0.0, 40.0, 2), Keypoint("right_edge", 60.0, 40.0, 0)),
    )
    found = Detections.from_annotations([crane, door])
    assert found.class_ids.tolist() == [CRANE, DOOR]
    assert found.truth_ids == ("crane-1", "door-1")
    assert found.keypoints[0, :, 2].tolist() == [1.0, 0.0, 1.0]
    assert found.keypoints[1, :, 2].tolist() == [1.0, 0.0, 0.0]  # third slot unused by doors
    everything = Detections.from_annotations([crane], min_visibility=1)
    assert everything.keypoints[0, :, 2].tolist() == [1.0, 1.0, 1.0]


# --- the representative point -------------------------------------------------------------


def test_the_representative_point_is_the_midpoint_of_arm_tips_or_door_edges() -> None:
    crane = np.array([[50.0, 10.0, 1.0], [40.0, 100.0, 0.9], [60.0, 104.0, 0.8]])
    assert representative_point(CRANE, crane).tolist() == [50.0, 102.0]  # type: ignore[union-attr]
    door = np.array([[0.0, 40.0, 1.0], [60.0, 44.0, 1.0], [0.0, 0.0, 0.0]])
    assert representative_point(DOOR, door).tolist() == [30.0, 42.0]  # type: ignore[union-attr]
    one_tip = crane.copy()
    one_tip[2, 2] = 0.1
    assert representative_point(CRANE, one_tip) is None


def test_the_hinge_is_a_cranes_gripper_centre_when_the_model_saw_it() -> None:
    crane = np.array([[50.0, 10.0, 0.7], [40.0, 100.0, 0.9], [60.0, 104.0, 0.8]])
    assert hinge_point(CRANE, crane).tolist() == [50.0, 10.0]  # type: ignore[union-attr]
    unseen = crane.copy()
    unseen[0, 2] = 0.2
    assert hinge_point(CRANE, unseen) is None
    assert hinge_point(DOOR, crane) is None  # a door has no hinge point


# --- the Kalman filter and SORT -----------------------------------------------------------


def test_the_kalman_filter_learns_a_constant_velocity() -> None:
    box = np.array([100.0, 100.0, 140.0, 180.0])
    motion = np.array([8.0, -3.0, 8.0, -3.0])
    kalman = KalmanBoxFilter(box)
    for step in range(1, 15):
        kalman.predict()
        kalman.update(box + step * motion)
    np.testing.assert_allclose(kalman.predict(), box + 15 * motion, atol=0.5)


def moving_box(
    step: int, start_x: float, velocity: float, y: float = 100.0
) -> tuple[float, float, float, float]:
    x = start_x + velocity * step
    return (x, y, x + 40.0, y + 120.0)


def test_identity_survives_a_short_gap_of_missed_detections() -> None:
    tracker = SortTracker(max_age=3, min_hits=3)
    ids: list[int] = []
    for step in range(20):
        if step in (8, 9, 10):  # the detector misses the crane for three frames
            reported = tracker.update(Detections.empty())
            assert reported == []
            continue
        reported = tracker.update(detections([moving_box(step, 50.0, 12.0)]))
        ids.extend(t.track_id for t in reported)
    assert set(ids) == {1}
    assert len(ids) == 17  # reported again at once after the gap: it stays confirmed


def test_a_gap_longer_than_max_age_starts_a_new_track() -> None:
    tracker = SortTracker(max_age=2, min_hits=1)
    for step in range(5):
        tracker.update(detections([moving_box(step, 50.0, 5.0)]))
    for _ in range(3):
        tracker.update(Detections.empty())
    (track,) = tracker.update(detections([moving_box(8, 50.0, 5.0)]))
    assert track.track_id == 2


def test_two_objects_crossing_in_the_image_keep_their_identities() -> None:
    tracker = SortTracker()
    seen: dict[int, set[str]] = {}
    for step in range(30):
        left_to_right = moving_box(step, 0.0, 15.0, y=100.0)
        right_to_left = moving_box(step, 435.0, -15.0, y=130.0)  # they overlap at step ~14
        frame = detections([left_to_right, right_to_left], ["a", "b"])
        if step % 2:
            frame = frame.select([1, 0])  # the detector's output order means nothing
        for track in tracker.update(frame):
            seen.setdefault(track.track_id, set()).add(str(track.truth_id))
    assert seen == {1: {"a"}, 2: {"b"}}


def test_low_frame_rate_motion_larger_than_the_box_is_still_one_track() -> None:
    # at 1 FPS a crane crossing the transverse view moves more than its width per frame
    fast = [detections([moving_box(step, 0.0, 55.0)]) for step in range(10)]
    with_gate = SortTracker()
    ids = {t.track_id for f in fast for t in with_gate.update(f)}
    assert ids == {1}
    reference = SortTracker(centre_gate=None)
    for frame in fast:
        reference.update(frame)
    assert reference.started == 10  # pure IoU: a new track every frame


def test_a_new_object_is_reported_after_min_hits() -> None:
    tracker = SortTracker(min_hits=3)
    for step in range(5):
        tracker.update(detections([moving_box(step, 0.0, 2.0)]))
    reported = []
    for step in range(5, 9):
        frame = detections([moving_box(step, 0.0, 2.0), moving_box(step, 300.0, 0.0)])
        reported.append(sorted(t.track_id for t in tracker.update(frame)))
    assert reported == [[1], [1], [1, 2], [1, 2]]


def test_track_ids_count_per_tracker_instance() -> None:
    first = SortTracker(min_hits=1)
    for step in range(3):
        first.update(detections([moving_box(step, 0.0, 500.0)]))  # jumps: a new id every frame
    assert first.started == 3
    fresh = SortTracker(min_hits=1)
    (track,) = fresh.update(detections([moving_box(0, 0.0, 1.0)]))
    assert track.track_id == 1


def test_a_track_carries_the_keypoints_of_its_matched_detection() -> None:
    tracker = SortTracker(min_hits=1)
    for step in range(4):
        frame = detections([moving_box(step, 10.0, 4.0)])
        (track,) = tracker.update(frame)
        np.testing.assert_array_equal(track.keypoints, frame.keypoints[0])
        x0, _, x1, y1 = frame.boxes_xyxy[0]
        assert track.representative_point.tolist() == [(x0 + x1) / 2, y1]  # type: ignore[union-attr]


def test_a_door_never_continues_a_crane_track() -> None:
    tracker = SortTracker(min_hits=1)
    tracker.update(detections([(0, 0, 40, 120)]))
    (track,) = tracker.update(detections([(0, 0, 40, 120)], class_ids=[DOOR]))
    assert track.track_id == 2
    assert track.class_id == DOOR
