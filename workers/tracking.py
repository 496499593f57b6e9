"""Per-camera tracking: SORT (Bewley et al. 2016, the paper's reference 24), written here.

The paper (section 3.2.1) keeps each crane's identity from frame to frame with "a simple object
tracker" and derives from each track a representative point, a linear combination of its
keypoints: for a crane the midpoint of its two arm tips (the paper's choice), for a furnace door
the midpoint of its two edges (``representative_point``).

SORT, as published (arXiv 1602.00763), and as built here:

- each track is a constant-velocity Kalman filter on the box state
  ``[u, v, s, r, du, dv, ds]``: centre (u, v) px, area s px^2, aspect ratio r = w / h (constant),
  and the velocities of u, v, s; it observes ``[u, v, s, r]``. The noise settings are the
  reference's (``KalmanBoxFilter``);
- every frame, each track predicts its box, detections are matched to predictions by the
  Hungarian algorithm on IoU (``linear_assignment``, written here: no SciPy) and a match with
  IoU under ``iou_threshold`` is refused; only detections of the track's class can match;
- extension for low frame rates (``centre_gate``): detections and tracks that IoU left
  unmatched are matched a second time, by the Hungarian algorithm on the distance between box
  centres in units of the predicted box's diagonal, refused above ``centre_gate``. At the
  paper's 1 FPS a crane crossing the transverse view moves more than its own width between
  frames, so its boxes never overlap and pure IoU would start a new track every frame;
  ``centre_gate=None`` gives the reference behaviour;
- a matched track is corrected with its detection and takes the detection's keypoints; an
  unmatched detection starts a tentative track; a track unmatched for more than ``max_age``
  frames is deleted;
- a track is reported once ``min_hits`` detections have matched it (the one that started it
  included). One deviation from the reference: a track
  confirmed once stays confirmed through a gap (the reference asks for ``min_hits`` consecutive
  hits again after every miss, which at the paper's 1 FPS would drop two seconds of telemetry
  after each missed frame).

Track ids count from 1 per ``SortTracker`` instance; nothing is global (the reference's class
counter ``KalmanBoxTracker.count`` is exactly what STYLE.md avoids). The reference code is GPL;
this is an independent implementation from the paper's description.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from workers.detections import CRANE, DOOR, Detections

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

MIN_KEYPOINT_CONFIDENCE = 0.5
"""A keypoint with at least this confidence counts as seen."""
GRIPPER_CENTRE = 0
"""Keypoint slot of a crane's gripper centre (the tongs' hinge)."""
ARM_TIPS = (1, 2)
"""Keypoint slots of the crane's left and right arm tips (``CRANE_KEYPOINTS``)."""
DOOR_EDGES = (0, 1)
"""Keypoint slots of the door's left and right edges (``DOOR_KEYPOINTS``)."""


def representative_point(
    class_id: int, keypoints: ArrayLike, min_confidence: float = MIN_KEYPOINT_CONFIDENCE
) -> FloatArray | None:
    """The paper's representative point p (eq. 2) in pixels, (2,), or None if not seen.

    Crane: the midpoint of the arm tips; door: the midpoint of its edges. ``keypoints`` is the
    (K, 3) array of one detection (x, y, confidence). Both keypoints must be seen: one tip alone
    does not say where the midpoint is (the tong opening varies).
    """
    marks = np.asarray(keypoints, dtype=np.float64)
    slots = ARM_TIPS if class_id == CRANE else DOOR_EDGES if class_id == DOOR else None
    if slots is None or marks.shape[0] <= max(slots):
        return None
    chosen = marks[list(slots)]
    if np.any(chosen[:, 2] < min_confidence):
        return None
    result: FloatArray = chosen[:, :2].mean(axis=0)
    return result


def hinge_point(
    class_id: int, keypoints: ArrayLike, min_confidence: float = MIN_KEYPOINT_CONFIDENCE
) -> FloatArray | None:
    """A crane's gripper centre (the tongs' hinge) in pixels, (2,), or None if not seen."""
    marks = np.asarray(keypoints, dtype=np.float64)
    if class_id != CRANE or marks.shape[0] <= GRIPPER_CENTRE:
        return None
    if marks[GRIPPER_CENTRE, 2] < min_confidence:
        return None
    result: FloatArray = marks[GRIPPER_CENTRE, :2].copy()
    return result


def linear_assignment(cost: ArrayLike) -> tuple[IntArray, IntArray]:
    """The minimum-cost one-to-one assignment of rows to columns (Hungarian algorithm).

    ``cost``: (N, M) finite. Returns (rows, cols), each (min(N, M),), rows ascending, such that
    ``cost[rows, cols].sum()`` is minimal over all assignments of min(N, M) pairs. Shortest
    augmenting paths with row and column potentials (Kuhn-Munkres in the O(n^2 m) form).
    """
    matrix = np.asarray(cost, dtype=np.float64)
    if matrix.ndim != 2:
        raise ValueError(f"cost must be a 2-D matrix, got shape {matrix.shape}")
    if not np.all(np.isfinite(matrix)):
        raise ValueError("cost must be finite (gate matches after assignment instead)")
    rows_n, cols_n = matrix.shape
    if rows_n == 0 or cols_n == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    if rows_n > cols_n:
        cols, rows = linear_assignment(matrix.T)
        order = np.argsort(rows)
        return rows[order], cols[order]
    a = matrix.tolist()
    inf = float("inf")
    u = [0.0] * (rows_n + 1)
    v = [0.0] * (cols_n + 1)
    owner = [0] * (cols_n + 1)  # owner[j]: the row (1-based) holding column j; 0 = free
    way = [0] * (cols_n + 1)
    for i in range(1, rows_n + 1):
        owner[0] = i
        j0 = 0
        min_to = [inf] * (cols_n + 1)
        used = [False] * (cols_n + 1)
        while True:
            used[j0] = True
            i0 = owner[j0]
            delta = inf
            j1 = 0
            row = a[i0 - 1]
            for j in range(1, cols_n + 1):
                if not used[j]:
                    reduced = row[j - 1] - u[i0] - v[j]
                    if reduced < min_to[j]:
                        min_to[j] = reduced
                        way[j] = j0
                    if min_to[j] < delta:
                        delta = min_to[j]
                        j1 = j
            for j in range(cols_n + 1):
                if used[j]:
                    u[owner[j]] += delta
                    v[j] -= delta
                else:
                    min_to[j] -= delta
            j0 = j1
            if owner[j0] == 0:
                break
        while j0:
            j1 = way[j0]
            owner[j0] = owner[j1]
            j0 = j1
    pairs = sorted((owner[j] - 1, j - 1) for j in range(1, cols_n + 1) if owner[j])
    return (
        np.array([r for r, _ in pairs], dtype=np.int64),
        np.array([c for _, c in pairs], dtype=np.int64),
    )


def iou_matrix(boxes_a: ArrayLike, boxes_b: ArrayLike) -> FloatArray:
    """Intersection over union of (N, 4) and (M, 4) xyxy boxes -> (N, M) in [0, 1]."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 4)
    x0 = np.maximum(a[:, None, 0], b[None, :, 0])
    y0 = np.maximum(a[:, None, 1], b[None, :, 1])
    x1 = np.minimum(a[:, None, 2], b[None, :, 2])
    y1 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        result: FloatArray = np.where(union > 0, inter / union, 0.0)
    return result


def box_to_measurement(box_xyxy: ArrayLike) -> FloatArray:
    """xyxy box -> SORT's measurement [u, v, s, r] (centre, area, aspect w / h)."""
    x0, y0, x1, y1 = np.asarray(box_xyxy, dtype=np.float64)
    w, h = max(x1 - x0, 1e-6), max(y1 - y0, 1e-6)
    return np.array([(x0 + x1) / 2, (y0 + y1) / 2, w * h, w / h])


def state_to_box(state: ArrayLike) -> FloatArray:
    """SORT's state (its first four entries [u, v, s, r]) -> xyxy box."""
    u, v, s, r = np.asarray(state, dtype=np.float64)[:4]
    w = float(np.sqrt(max(s * r, 0.0)))
    h = s / w if w > 0 else 0.0
    return np.array([u - w / 2, v - h / 2, u + w / 2, v + h / 2])


class KalmanBoxFilter:
    """SORT's constant-velocity Kalman filter on [u, v, s, r, du, dv, ds] (reference noise)."""

    _H = np.eye(4, 7)

    def __init__(self, box_xyxy: ArrayLike) -> None:
        self.transition = np.eye(7)
        self.transition[0, 4] = self.transition[1, 5] = self.transition[2, 6] = 1.0
        self.measurement_noise = np.diag([1.0, 1.0, 10.0, 10.0])
        self.process_noise = np.diag([1.0, 1.0, 1.0, 1.0, 0.01, 0.01, 0.0001])
        self.covariance = np.diag([10.0, 10.0, 10.0, 10.0, 1e4, 1e4, 1e4])
        self.state = np.zeros(7)
        self.state[:4] = box_to_measurement(box_xyxy)

    def predict(self) -> FloatArray:
        """Advance one frame; returns the predicted box (xyxy). Area never goes negative."""
        if self.state[2] + self.state[6] <= 0:
            self.state[6] = 0.0
        self.state = self.transition @ self.state
        self.covariance = self.transition @ self.covariance @ self.transition.T + self.process_noise
        return self.box

    def update(self, box_xyxy: ArrayLike) -> None:
        """Correct with an observed box (xyxy)."""
        h = self._H
        innovation = box_to_measurement(box_xyxy) - h @ self.state
        s = h @ self.covariance @ h.T + self.measurement_noise
        gain = self.covariance @ h.T @ np.linalg.inv(s)
        self.state = self.state + gain @ innovation
        self.covariance = (np.eye(7) - gain @ h) @ self.covariance

    @property
    def box(self) -> FloatArray:
        return state_to_box(self.state)


@dataclass(frozen=True)
class Track:
    """What the tracker knows about one object after a frame (a snapshot; immutable)."""

    track_id: int
    """1, 2, ... per tracker instance, in order of creation."""
    class_id: int
    box_xyxy: FloatArray
    """The filter's box after this frame (corrected if matched, predicted if not), px."""
    keypoints: FloatArray
    """(K, 3) of the last matched detection."""
    score: float
    hits: int
    """Frames with a matched detection, in all."""
    age: int
    """Frames since the track began."""
    frames_since_update: int
    """0 when a detection matched this frame."""
    confirmed: bool
    truth_id: str | None = None
    """The true object of the last matched detection, where the detections carry it."""

    @property
    def matched(self) -> bool:
        return self.frames_since_update == 0

    @property
    def representative_point(self) -> FloatArray | None:
        """The paper's p (eq. 2), px: midpoint of arm tips or door edges; None if unseen."""
        return representative_point(self.class_id, self.keypoints)

    @property
    def hinge_point(self) -> FloatArray | None:
        """A crane's gripper centre, px, straight above its representative point; or None."""
        return hinge_point(self.class_id, self.keypoints)


class Tracker(Protocol):
    """A per-camera tracker: detections of one frame in, the tracks reported for it out."""

    def update(self, detections: Detections) -> list[Track]: ...


class _LiveTrack:
    """Mutable state of one track inside ``SortTracker``."""

    __slots__ = (
        "age",
        "class_id",
        "filter",
        "frames_since_update",
        "hits",
        "keypoints",
        "score",
        "track_id",
        "truth_id",
    )

    def __init__(
        self,
        track_id: int,
        class_id: int,
        box: FloatArray,
        keypoints: FloatArray,
        score: float,
        truth_id: str | None,
    ) -> None:
        self.track_id = track_id
        self.class_id = class_id
        self.filter = KalmanBoxFilter(box)
        self.keypoints = keypoints
        self.score = score
        self.truth_id = truth_id
        self.hits = 1
        self.age = 0
        self.frames_since_update = 0


class SortTracker:
    """SORT for one camera (module docstring). ``update`` once per frame, in frame order."""

    def __init__(
        self,
        *,
        max_age: int = 3,
        min_hits: int = 3,
        iou_threshold: float = 0.3,
        centre_gate: float | None = 1.0,
    ) -> None:
        if max_age < 0 or min_hits < 1 or not 0 <= iou_threshold <= 1:
            raise ValueError("need max_age >= 0, min_hits >= 1, 0 <= iou_threshold <= 1")
        if centre_gate is not None and centre_gate <= 0:
            raise ValueError("centre_gate must be positive (or None for IoU only)")
        self.max_age = max_age
        self.min_hits = min_hits
        self.iou_threshold = iou_threshold
        self.centre_gate = centre_gate
        self._tracks: list[_LiveTrack] = []
        self._next_id = 1
        self._frames = 0

    @property
    def frame_count(self) -> int:
        """Frames seen so far."""
        return self._frames

    @property
    def started(self) -> int:
        """Tracks started so far (the last id handed out)."""
        return self._next_id - 1

    def update(self, detections: Detections) -> list[Track]:
        """Match one frame's detections; returns the confirmed tracks matched in this frame.

        Tracks are reported in order of id. During the first ``min_hits`` frames of the
        tracker every matched track is reported (as the reference does), so a stream starts
        with its objects at once.
        """
        self._frames += 1
        predicted = np.zeros((len(self._tracks), 4))
        for k, track in enumerate(self._tracks):
            predicted[k] = track.filter.predict()
            track.age += 1
            track.frames_since_update += 1
        keep = np.all(np.isfinite(predicted), axis=1)
        if not keep.all():
            self._tracks = [t for t, ok in zip(self._tracks, keep, strict=True) if ok]
            predicted = predicted[keep]
        matches, unmatched = self._associate(detections, predicted)
        for det, k in matches:
            track = self._tracks[k]
            track.filter.update(detections.boxes_xyxy[det])
            track.keypoints = detections.keypoints[det].copy()
            track.score = float(detections.scores[det])
            track.truth_id = None if detections.truth_ids is None else detections.truth_ids[det]
            track.hits += 1
            track.frames_since_update = 0
        for det in unmatched:
            self._tracks.append(
                _LiveTrack(
                    self._next_id,
                    int(detections.class_ids[det]),
                    detections.boxes_xyxy[det],
                    detections.keypoints[det].copy(),
                    float(detections.scores[det]),
                    None if detections.truth_ids is None else detections.truth_ids[det],
                )
            )
            self._next_id += 1
        self._tracks = [t for t in self._tracks if t.frames_since_update <= self.max_age]
        return [t for t in self.tracks if t.matched and t.confirmed]

    @property
    def tracks(self) -> list[Track]:
        """Every live track (tentative, confirmed, coasting), as snapshots, by id."""
        warm_up = self._frames <= self.min_hits
        return [
            Track(
                track_id=t.track_id,
                class_id=t.class_id,
                box_xyxy=t.filter.box,
                keypoints=t.keypoints.copy(),
                score=t.score,
                hits=t.hits,
                age=t.age,
                frames_since_update=t.frames_since_update,
                confirmed=t.hits >= self.min_hits or warm_up,
                truth_id=t.truth_id,
            )
            for t in sorted(self._tracks, key=lambda t: t.track_id)
        ]

    def _associate(
        self, detections: Detections, predicted: FloatArray
    ) -> tuple[list[tuple[int, int]], list[int]]:
        """(detection, track) matches, and the detections left unmatched."""
        count = len(detections)
        if count == 0 or len(self._tracks) == 0:
            return [], list(range(count))
        track_classes = np.array([t.class_id for t in self._tracks])
        same_class = detections.class_ids[:, None] == track_classes[None, :]
        iou = np.where(same_class, iou_matrix(detections.boxes_xyxy, predicted), 0.0)
        rows, cols = linear_assignment(-iou)
        threshold = self.iou_threshold
        matches = [
            (int(r), int(c)) for r, c in zip(rows, cols, strict=True) if iou[r, c] >= threshold
        ]
        if self.centre_gate is not None:
            free_dets = sorted(set(range(count)) - {d for d, _ in matches})
            free_tracks = sorted(set(range(len(self._tracks))) - {k for _, k in matches})
            if free_dets and free_tracks:
                distance = centre_distance(detections.boxes_xyxy[free_dets], predicted[free_tracks])
                allowed = same_class[np.ix_(free_dets, free_tracks)] & (
                    distance <= self.centre_gate
                )
                big = float(self.centre_gate) * 10 + 1
                rows, cols = linear_assignment(np.where(allowed, distance, big))
                matches += [
                    (free_dets[r], free_tracks[c])
                    for r, c in zip(rows, cols, strict=True)
                    if allowed[r, c]
                ]
        matched = {d for d, _ in matches}
        return matches, [d for d in range(count) if d not in matched]


def centre_distance(boxes: ArrayLike, reference: ArrayLike) -> FloatArray:
    """(N, M): distance between the centres of (N, 4) boxes and (M, 4) reference boxes (xyxy),
    in units of each reference box's diagonal."""
    a = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(reference, dtype=np.float64).reshape(-1, 4)
    centre_a = (a[:, :2] + a[:, 2:]) / 2
    centre_b = (b[:, :2] + b[:, 2:]) / 2
    diagonal = np.maximum(np.linalg.norm(b[:, 2:] - b[:, :2], axis=1), 1e-6)
    result: FloatArray = (
        np.linalg.norm(centre_a[:, None, :] - centre_b[None, :, :], axis=2) / diagonal[None, :]
    )
    return result


def track_all(tracker: Tracker, frames: Sequence[Detections]) -> list[list[Track]]:
    """Run ``tracker`` over a sequence of frames; the reported tracks of each."""
    return [tracker.update(frame) for frame in frames]
