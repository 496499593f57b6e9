"""Pose model metrics as the paper's Table 3 reports them: per class box and keypoint mAP@0.5,
precision and recall (pure NumPy, no I/O; ``training.pose_eval`` feeds it frames).

Similarities:

- ``box_iou``: intersection over union of (x0, y0, x1, y1) boxes;
- ``object_keypoint_similarity``: OKS as Ultralytics' ``PoseValidator`` computes it
  (``ultralytics.utils.metrics.kpt_iou``): for a ground truth with box w x h, area
  ``A = w * h * 0.53`` and per keypoint ``e = d^2 / ((2 sigma)^2 * (A + eps) * 2)`` with ``d``
  the pixel distance to the prediction; OKS is the mean of ``exp(-e)`` over the ground truth's
  *labelled* keypoints (visibility > 0: hidden keypoints, v = 1, count; out-of-frame ones, v = 0,
  do not). ``sigma = 1 / k`` for a class of k keypoints (crane 3, door 2; ``DEFAULT_SIGMAS``).
  Ultralytics takes k from the dataset's ``kpt_shape``, which pads the door to three slots, so
  it would use 1/3 for the door too; the door's own two keypoints are what the model is asked
  for, so 1/2 is the honest tolerance here (pass ``sigmas`` to get Ultralytics' figure). The
  predicted keypoints' confidences play no part, as in Ultralytics. Unlike Ultralytics (which
  divides by ``labelled + eps``), the mean is exact, so a perfect prediction scores exactly 1.

Matching, per frame and class, COCO style: predictions in order of decreasing score, each takes
the not yet matched ground truth it is most similar to, if that similarity is at least the
threshold (box IoU >= 0.5 for the box metric, OKS >= 0.5 for the keypoint metric); a prediction
that takes none is a false positive, a ground truth that no prediction took is a miss. Classes
never match each other.

Ground truth objects with no labelled keypoint (every keypoint out of the frame, e.g. a door
whose bottom edge is cut off by the image border) are part of the box metric but left out of
the keypoint metric: there is nothing to compare a predicted keypoint with, and Ultralytics'
choice (OKS 0, so a miss) would charge the model for keypoints no one could see. A prediction
whose best box match (IoU >= 0.5, over all ground truth of its class in the frame) is such an
object and that takes no labelled ground truth by OKS is *ignored* in the keypoint metric:
neither a true nor a false positive (COCO treats detections of its ignored objects this way).
Duplicates on such an object are still false positives of the box metric.

A crane's two arm tips are scored as an unordered pair (``SYMMETRIC_SLOTS``): its tongs are
symmetric, and which arm is "left" (towards smaller y) shows on the left of one longitudinal
camera's image, on the right of the camera facing it, and in front of or behind the other in a
transverse view, which no single image can tell. Each prediction is compared with the ground
truth in the better of the two orders (OKS and pixel errors alike). The localization uses the
midpoint of the tips, which the order does not change.

AP is COCO's 101-point interpolated AP: precision is made monotone (each point takes the best
precision at any higher recall, the "envelope") and averaged at recall 0, 0.01, ..., 1, a recall
never reached contributing 0 (``average_precision``). Ultralytics integrates the same envelope
instead, so its figure can differ slightly in the last digits.

``PoseMetrics`` accumulates frames (``add``) and answers per class (``class_metrics``): AP over
all predictions given (run the estimator with a low threshold, as Ultralytics' ``val`` does with
0.001, or AP is cut off where the threshold stops the curve), and precision and recall at a
confidence threshold (box matching: matching in score order means a prediction's match does not
depend on the predictions scored below it, so thresholding after matching is exact). It also
keeps, for predictions matched by box, the pixel distance of each keypoint slot to its labelled
ground truth, reported as a median per slot (how far off a localization built on the keypoints
would start); as in OKS, the predicted keypoint's confidence is not consulted. And per size
class of the ground truth (its box's narrow side: under 8, 8-16, 16-32, 32 px or more), the
share some prediction took by box at any score (``SizeRecall``): the highest recall the box AP
can reach among such objects, so a low AP says whether small objects or others hold it down.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim.annotate import Box, BoxKind, clipped_box
from workers.detections import (
    CLASS_NAMES,
    CRANE,
    CRANE_KEYPOINTS,
    DOOR,
    DOOR_KEYPOINTS,
    KEYPOINT_COUNT,
    AnnotatedObject,
    Detections,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

IOU_THRESHOLD: Final = 0.5
OKS_THRESHOLD: Final = 0.5
AREA_FACTOR: Final = 0.53
"""Ultralytics' box-area-to-object-area factor for OKS (COCO's segment areas are about that)."""
EPS: Final = 1e-7
CLASS_KEYPOINT_NAMES: Final[Mapping[int, tuple[str, ...]]] = {
    CRANE: CRANE_KEYPOINTS,
    DOOR: DOOR_KEYPOINTS,
}
"""Each class's keypoints, in the order of their ``Detections`` slots."""
DEFAULT_SIGMAS: Final[Mapping[int, float]] = {
    class_id: 1.0 / len(names) for class_id, names in CLASS_KEYPOINT_NAMES.items()
}
SYMMETRIC_SLOTS: Final[Mapping[int, tuple[int, int]]] = {CRANE: (1, 2)}
"""Slot pairs that are one unordered pair: the crane's arm tips (module docstring)."""
RECALL_POINTS: Final = np.linspace(0.0, 1.0, 101)
"""COCO's recall thresholds (``recThrs``)."""
SIZE_BINS_PX: Final = (8.0, 16.0, 32.0)
"""Edges of the size classes ``SizeRecall`` reports, by a box's narrow side in pixels."""


# --- similarities and matching -------------------------------------------------------------------


def box_iou(boxes_a: ArrayLike, boxes_b: ArrayLike) -> FloatArray:
    """(N, 4) and (M, 4) (x0, y0, x1, y1) boxes -> (N, M) IoU (0 where both are empty)."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 4)
    low = np.maximum(a[:, None, :2], b[None, :, :2])
    high = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(high - low, 0.0, None), axis=2)
    area_a = np.prod(np.clip(a[:, 2:] - a[:, :2], 0.0, None), axis=1)
    area_b = np.prod(np.clip(b[:, 2:] - b[:, :2], 0.0, None), axis=1)
    union = area_a[:, None] + area_b[None, :] - inter
    iou: FloatArray = np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)
    return iou


def object_keypoint_similarity(
    predicted: ArrayLike, truth: ArrayLike, truth_boxes: ArrayLike, sigma: float
) -> FloatArray:
    """(N, K, 2+) predicted keypoints (x, y, ...) against (M, K, 3) ground truth (x, y, v) with
    its (M, 4) boxes -> (N, M) OKS (module docstring). A ground truth with no labelled keypoint
    gets OKS 0 against everything; ``PoseMetrics`` leaves such objects out."""
    p = np.asarray(predicted, dtype=np.float64)
    t = np.asarray(truth, dtype=np.float64)
    boxes = np.asarray(truth_boxes, dtype=np.float64).reshape(-1, 4)
    if p.ndim != 3 or t.ndim != 3 or p.shape[1] != t.shape[1] or p.shape[2] < 2:
        raise ValueError(f"keypoints must be (N, K, 2+) and (M, K, 3), got {p.shape}, {t.shape}")
    if len(boxes) != len(t):
        raise ValueError(f"{len(t)} ground truth objects but {len(boxes)} boxes")
    area = np.prod(boxes[:, 2:] - boxes[:, :2], axis=1) * AREA_FACTOR
    d2 = np.sum((p[:, None, :, :2] - t[None, :, :, :2]) ** 2, axis=3)  # (N, M, K)
    e = d2 / ((2 * sigma) ** 2 * (area[None, :, None] + EPS) * 2)
    labelled = t[:, :, 2] > 0  # (M, K)
    count = labelled.sum(axis=1)
    total = np.sum(np.exp(-e) * labelled[None], axis=2)
    oks: FloatArray = np.divide(
        total, count[None, :], out=np.zeros_like(total), where=count[None, :] > 0
    )
    return oks


def greedy_match(scores: ArrayLike, similarity: ArrayLike, threshold: float) -> IntArray:
    """(N,) scores and (N, M) similarity -> (N,) the ground truth each prediction took, or -1.

    COCO's rule: predictions by decreasing score (ties: earlier first), each taking the most
    similar ground truth not yet taken whose similarity is at least ``threshold``.
    """
    score = np.asarray(scores, dtype=np.float64).reshape(-1)
    sim = np.asarray(similarity, dtype=np.float64).reshape(len(score), -1)
    matched = np.full(len(score), -1, dtype=np.int64)
    taken = np.zeros(sim.shape[1], dtype=bool)
    for i in np.argsort(-score, kind="stable"):
        candidates = np.where(~taken & (sim[i] >= threshold), sim[i], -np.inf)
        if candidates.size and np.isfinite(candidates.max()):
            j = int(np.argmax(candidates))
            matched[i] = j
            taken[j] = True
    return matched


def average_precision(
    scores: ArrayLike, true_positive: ArrayLike, truth_count: int
) -> float | None:
    """COCO's 101-point interpolated AP of predictions (``scores``, whether each is a true
    positive) against ``truth_count`` ground truth objects; None when there is none (undefined,
    COCO's -1)."""
    if truth_count <= 0:
        return None
    score = np.asarray(scores, dtype=np.float64).reshape(-1)
    hit = np.asarray(true_positive, dtype=bool).reshape(-1)
    if not len(score):
        return 0.0
    order = np.argsort(-score, kind="mergesort")  # COCO's: stable, so ties keep their order
    hits = np.cumsum(hit[order])
    recall = hits / truth_count
    precision = hits / np.arange(1, len(order) + 1)
    envelope = np.maximum.accumulate(precision[::-1])[::-1]
    at = np.searchsorted(recall, RECALL_POINTS, side="left")
    reached = at < len(envelope)
    sampled = np.zeros(len(RECALL_POINTS))
    sampled[reached] = envelope[at[reached]]
    return float(sampled.mean())


# --- ground truth --------------------------------------------------------------------------------


class TruthObject(AnnotatedObject, Protocol):
    """An object of the twin's 2-D ground truth (``sim.annotate.Annotation``), typed
    structurally, with the box a dataset labels it with (``Annotation.labelled_box``)."""

    def labelled_box(self, boxes: BoxKind = "projected") -> Box | None: ...
    @property
    def occluded(self) -> bool: ...


@dataclass(frozen=True, eq=False)
class FrameTruth:
    """The ground truth of one frame: M objects, K keypoint slots (``Detections``' slots).

    ``class_ids`` (M,); ``boxes_xyxy`` (M, 4) pixels; ``keypoints`` (M, K, 3) (x_px, y_px,
    visibility 0 outside the frame or no such keypoint / 1 hidden / 2 visible).
    """

    class_ids: IntArray
    boxes_xyxy: FloatArray
    keypoints: FloatArray

    def __post_init__(self) -> None:
        class_ids = np.asarray(self.class_ids, dtype=np.int64).reshape(-1)
        count = len(class_ids)
        boxes = np.asarray(self.boxes_xyxy, dtype=np.float64).reshape(count, 4)
        keypoints = np.asarray(self.keypoints, dtype=np.float64)
        if keypoints.ndim != 3 or keypoints.shape[0] != count or keypoints.shape[2] != 3:
            raise ValueError(f"keypoints must have shape ({count}, K, 3), got {keypoints.shape}")
        if np.any((class_ids < 0) | (class_ids >= len(CLASS_NAMES))):
            raise ValueError(f"class_ids must be in 0..{len(CLASS_NAMES) - 1}")
        object.__setattr__(self, "class_ids", class_ids)
        object.__setattr__(self, "boxes_xyxy", boxes)
        object.__setattr__(self, "keypoints", keypoints)

    def __len__(self) -> int:
        return len(self.class_ids)

    @classmethod
    def empty(cls, keypoint_count: int = KEYPOINT_COUNT) -> FrameTruth:
        return cls(np.zeros(0, np.int64), np.zeros((0, 4)), np.zeros((0, keypoint_count, 3)))

    @classmethod
    def from_annotations(
        cls,
        annotations: Sequence[TruthObject],
        width_px: int,
        height_px: int,
        keypoint_count: int = KEYPOINT_COUNT,
        boxes: BoxKind = "projected",
    ) -> FrameTruth:
        """The frame's ``sim.annotate.Annotation`` values as the model was trained on them,
        cranes boxed by ``boxes`` (``Annotation.labelled_box``).

        As ``sim.datasets.yolo_label_lines`` writes the labels: an object the camera cannot see
        (``Annotation.occluded``) left out, boxes clipped to the frame, an object with nothing
        left in it dropped, keypoints placed by name in their class's slot
        order (``CLASS_KEYPOINT_NAMES``; a keypoint not given is unlabelled) and clipped to the
        frame, one out of the frame (v = 0) unlabelled.
        """
        class_ids: list[int] = []
        found: list[tuple[float, float, float, float]] = []
        keypoints: list[FloatArray] = []
        for a in annotations:
            if a.kind not in CLASS_NAMES:
                raise ValueError(f"unknown annotation class {a.kind!r}")
            class_id = CLASS_NAMES.index(a.kind)
            if a.occluded:
                continue
            labelled = a.labelled_box(boxes)
            box = clipped_box(labelled, width_px, height_px) if labelled is not None else None
            if box is None:
                continue
            x0, y0, x1, y1 = box
            by_name = {k.name: k for k in a.keypoints}
            slots = np.zeros((keypoint_count, 3))
            for slot, name in enumerate(CLASS_KEYPOINT_NAMES[class_id]):
                point = by_name.get(name)
                if point is None or point.visibility == 0:
                    continue
                slots[slot] = (
                    min(max(point.x_px, 0.0), width_px),
                    min(max(point.y_px, 0.0), height_px),
                    point.visibility,
                )
            class_ids.append(class_id)
            found.append((x0, y0, x1, y1))
            keypoints.append(slots)
        if not class_ids:
            return cls.empty(keypoint_count)
        return cls(np.array(class_ids), np.array(found), np.stack(keypoints))

    def of_class(self, class_id: int) -> FrameTruth:
        keep = self.class_ids == class_id
        return FrameTruth(self.class_ids[keep], self.boxes_xyxy[keep], self.keypoints[keep])


# --- the accumulator -----------------------------------------------------------------------------


@dataclass(frozen=True)
class KeypointError:
    """The median pixel distance of one keypoint slot over the predictions matched by box."""

    name: str
    median_px: float | None
    count: int


@dataclass(frozen=True)
class SizeRecall:
    """Of the ground truth objects whose box's narrow side is in ``[low_px, high_px)``, the
    share some prediction matched by box at any score: the most recall AP can reach there."""

    low_px: float
    high_px: float | None
    """None: no upper edge."""
    instances: int
    matched: int

    @property
    def label(self) -> str:
        if self.low_px == 0:
            return f"under {self.high_px:g} px"
        if self.high_px is None:
            return f"{self.low_px:g} px or more"
        return f"{self.low_px:g}-{self.high_px:g} px"

    @property
    def recall(self) -> float | None:
        return self.matched / self.instances if self.instances else None

    def to_json(self) -> dict[str, Any]:
        return {
            "low_px": self.low_px,
            "high_px": self.high_px,
            "instances": self.instances,
            "matched": self.matched,
            "recall": self.recall,
        }


@dataclass(frozen=True)
class ClassMetrics:
    """One class's row of Table 3, and what it was computed from."""

    class_id: int
    name: str
    images: int
    """Frames whose ground truth holds this class."""
    instances: int
    """Ground truth objects (the box metric's)."""
    keypoint_instances: int
    """Those with at least one labelled keypoint (the keypoint metric's)."""
    predictions: int
    """All predictions given (AP ranks them all)."""
    box_ap50: float | None
    keypoint_ap50: float | None
    conf_threshold: float
    predictions_at_threshold: int
    precision: float | None
    """Box precision at ``conf_threshold``; None without a prediction there."""
    recall: float | None
    """Box recall at ``conf_threshold``; None without ground truth."""
    keypoint_errors: tuple[KeypointError, ...]
    """Per slot of the class, over box-matched predictions at ``conf_threshold``."""
    box_recall_by_size: tuple[SizeRecall, ...] = ()
    """Box recall at any score per size class (``SIZE_BINS_PX``): where the misses are."""

    def to_json(self) -> dict[str, Any]:
        return {
            "class_id": self.class_id,
            "images": self.images,
            "instances": self.instances,
            "keypoint_instances": self.keypoint_instances,
            "predictions": self.predictions,
            "box_map50": self.box_ap50,
            "keypoint_map50": self.keypoint_ap50,
            "conf_threshold": self.conf_threshold,
            "predictions_at_threshold": self.predictions_at_threshold,
            "precision": self.precision,
            "recall": self.recall,
            "keypoint_median_error_px": {
                e.name: {"median_px": e.median_px, "count": e.count} for e in self.keypoint_errors
            },
            "box_recall_by_size": [r.to_json() for r in self.box_recall_by_size],
        }


@dataclass
class _ClassTally:
    """What ``PoseMetrics`` keeps of one class: one entry per prediction, counts of the truth."""

    scores: list[FloatArray] = field(default_factory=list)
    box_hit: list[BoolArray] = field(default_factory=list)
    keypoint_hit: list[BoolArray] = field(default_factory=list)
    keypoint_ignored: list[BoolArray] = field(default_factory=list)
    errors_px: list[FloatArray] = field(default_factory=list)
    """(P, K) distance per slot to the box-matched ground truth; NaN: unmatched or unlabelled."""
    images: int = 0
    instances: int = 0
    keypoint_instances: int = 0
    size_instances: IntArray = field(default_factory=lambda: np.zeros(len(SIZE_BINS_PX) + 1, int))
    size_matched: IntArray = field(default_factory=lambda: np.zeros(len(SIZE_BINS_PX) + 1, int))
    """Per size class (``SIZE_BINS_PX``): ground truth objects, and those matched by box."""


def _joined(parts: list[Any], empty: NDArray[Any]) -> NDArray[Any]:
    return np.concatenate(parts) if parts else empty


class PoseMetrics:
    """Accumulates frames of predictions and ground truth; answers Table 3 per class."""

    def __init__(
        self,
        iou_threshold: float = IOU_THRESHOLD,
        oks_threshold: float = OKS_THRESHOLD,
        sigmas: Mapping[int, float] = DEFAULT_SIGMAS,
        symmetric: Mapping[int, tuple[int, int]] = SYMMETRIC_SLOTS,
    ) -> None:
        missing = sorted(set(CLASS_KEYPOINT_NAMES) - set(sigmas))
        if missing:
            raise ValueError(f"sigmas: no sigma for classes {missing}")
        self.iou_threshold = iou_threshold
        self.oks_threshold = oks_threshold
        self.sigmas = dict(sigmas)
        self.symmetric = dict(symmetric)
        self.frames = 0
        self._tallies = {class_id: _ClassTally() for class_id in CLASS_KEYPOINT_NAMES}

    def add(self, predictions: Detections, truth: FrameTruth) -> None:
        """One frame: its predictions and ground truth (the same keypoint slots)."""
        if predictions.keypoint_count != truth.keypoints.shape[1]:
            raise ValueError(
                f"predictions have {predictions.keypoint_count} keypoint slots, "
                f"the ground truth {truth.keypoints.shape[1]}"
            )
        self.frames += 1
        for class_id, tally in self._tallies.items():
            self._add_class(
                tally, class_id, predictions.of_class(class_id), truth.of_class(class_id)
            )

    def _add_class(
        self, tally: _ClassTally, class_id: int, predicted: Detections, truth: FrameTruth
    ) -> None:
        has_keypoints: BoolArray = np.any(truth.keypoints[:, :, 2] > 0, axis=1)
        tally.images += bool(len(truth))
        tally.instances += len(truth)
        tally.keypoint_instances += int(has_keypoints.sum())
        sides = truth.boxes_xyxy[:, 2:] - truth.boxes_xyxy[:, :2]
        size_class = np.searchsorted(SIZE_BINS_PX, sides.min(axis=1), side="right")
        np.add.at(tally.size_instances, size_class, 1)
        count = len(predicted)
        if not count:
            return
        scores = predicted.scores
        iou = box_iou(predicted.boxes_xyxy, truth.boxes_xyxy)
        box_match = greedy_match(scores, iou, self.iou_threshold)
        np.add.at(tally.size_matched, size_class[box_match[box_match >= 0]], 1)

        kept = np.flatnonzero(has_keypoints)
        orders = [predicted.keypoints]
        pair = self.symmetric.get(class_id)
        if pair is not None:
            swapped = predicted.keypoints.copy()
            swapped[:, [pair[0], pair[1]]] = predicted.keypoints[:, [pair[1], pair[0]]]
            orders.append(swapped)
        oks = np.max(
            [
                object_keypoint_similarity(
                    keypoints, truth.keypoints[kept], truth.boxes_xyxy[kept], self.sigmas[class_id]
                )
                for keypoints in orders
            ],
            axis=0,
        )
        keypoint_hit = greedy_match(scores, oks, self.oks_threshold) >= 0
        ignored = np.zeros(count, dtype=bool)
        if len(truth) and not has_keypoints.all():
            best = np.argmax(iou, axis=1)
            best_iou = iou[np.arange(count), best]
            ignored = ~keypoint_hit & (best_iou >= self.iou_threshold) & ~has_keypoints[best]

        errors = np.full((count, truth.keypoints.shape[1]), np.nan)
        rows = np.flatnonzero(box_match >= 0)
        if len(rows):
            matched = truth.keypoints[box_match[rows]]
            labelled = matched[:, :, 2] > 0
            nearest: FloatArray | None = None
            for keypoints in orders:
                distance = np.linalg.norm(keypoints[rows, :, :2] - matched[:, :, :2], axis=2)
                distance = np.where(labelled, distance, np.nan)
                if nearest is None:
                    nearest = distance
                    continue
                closer = np.nansum(distance, axis=1) < np.nansum(nearest, axis=1)
                nearest[closer] = distance[closer]
            errors[rows] = nearest

        tally.scores.append(np.asarray(scores, dtype=np.float64))
        tally.box_hit.append(box_match >= 0)
        tally.keypoint_hit.append(keypoint_hit)
        tally.keypoint_ignored.append(ignored)
        tally.errors_px.append(errors)

    def class_metrics(self, class_id: int, conf_threshold: float = 0.25) -> ClassMetrics:
        """Table 3's row for ``class_id``: AP over all predictions, P and R at the threshold."""
        tally = self._tallies[class_id]
        names = CLASS_KEYPOINT_NAMES[class_id]
        scores = _joined(tally.scores, np.zeros(0))
        box_hit = _joined(tally.box_hit, np.zeros(0, bool))
        keypoint_hit = _joined(tally.keypoint_hit, np.zeros(0, bool))
        counted = ~_joined(tally.keypoint_ignored, np.zeros(0, bool))
        errors = _joined(tally.errors_px, np.zeros((0, KEYPOINT_COUNT)))

        above = scores >= conf_threshold
        shown = int(above.sum())
        hits = int(box_hit[above].sum())
        slot_errors = []
        for slot, name in enumerate(names):
            values = errors[above, slot] if errors.size else np.zeros(0)
            values = values[np.isfinite(values)]
            median = float(np.median(values)) if len(values) else None
            slot_errors.append(KeypointError(name, median, len(values)))
        return ClassMetrics(
            class_id=class_id,
            name=CLASS_NAMES[class_id],
            images=tally.images,
            instances=tally.instances,
            keypoint_instances=tally.keypoint_instances,
            predictions=len(scores),
            box_ap50=average_precision(scores, box_hit, tally.instances),
            keypoint_ap50=average_precision(
                scores[counted], keypoint_hit[counted], tally.keypoint_instances
            ),
            conf_threshold=conf_threshold,
            predictions_at_threshold=shown,
            precision=hits / shown if shown else None,
            recall=hits / tally.instances if tally.instances else None,
            keypoint_errors=tuple(slot_errors),
            box_recall_by_size=tuple(
                SizeRecall(low, high, int(n), int(m))
                for low, high, n, m in zip(
                    (0.0, *SIZE_BINS_PX),
                    (*SIZE_BINS_PX, None),
                    tally.size_instances,
                    tally.size_matched,
                    strict=True,
                )
            ),
        )

    def summary(self, conf_threshold: float = 0.25) -> tuple[ClassMetrics, ...]:
        """Every class's row, in class id order (crane, door)."""
        return tuple(self.class_metrics(c, conf_threshold) for c in sorted(self._tallies))
