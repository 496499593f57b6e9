"""One validated detections type: what a pose estimator says about one frame (paper eq. 1).

``PE(F_t^c) = O_t^c``: each detection has a class label, a bounding box and keypoints. Every
perception stage after pose estimation (tracking, localization, proposals) reads this one type,
so its arrays are checked once, here, in ``__post_init__`` (after roboflow/supervision's
``Detections``). Shapes, with N detections and K keypoint slots:

- ``class_ids``: (N,) int, ``CRANE`` or ``DOOR``;
- ``boxes_xyxy``: (N, 4) float pixels, (x0, y0, x1, y1) with x0 <= x1, y0 <= y1;
- ``scores``: (N,) float in [0, 1];
- ``keypoints``: (N, K, 3) float, (x_px, y_px, confidence in [0, 1]). K is shared by the
  classes (a multi-class pose head has one keypoint count): the crane uses all three slots
  (``CRANE_KEYPOINTS``), the door the first two (``DOOR_KEYPOINTS``) and leaves the third at
  confidence 0. A keypoint the model did not see has confidence 0 (its x, y mean nothing).

``truth_ids`` (optional) names the true object behind each detection when the detections were
made from the twin's annotations (tests, perfect-perception runs); a model never sets it and no
perception stage reads it.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Final, Protocol

import numpy as np
from numpy.typing import NDArray

CRANE: Final = 0
DOOR: Final = 1
CLASS_NAMES: Final = ("crane", "door")
CRANE_KEYPOINTS: Final = ("gripper_centre", "left_arm_tip", "right_arm_tip")
DOOR_KEYPOINTS: Final = ("left_edge", "right_edge")
KEYPOINT_COUNT: Final = 3

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


class AnnotatedKeypoint(Protocol):
    """A keypoint of the twin's 2-D ground truth (``sim.annotate.Keypoint``)."""

    @property
    def name(self) -> str: ...
    @property
    def x_px(self) -> float: ...
    @property
    def y_px(self) -> float: ...
    @property
    def visibility(self) -> int: ...


class AnnotatedObject(Protocol):
    """An object of the twin's 2-D ground truth (``sim.annotate.Annotation``)."""

    @property
    def kind(self) -> str: ...
    @property
    def object_id(self) -> str: ...
    @property
    def box_px(self) -> tuple[float, float, float, float]: ...
    @property
    def keypoints(self) -> Sequence[AnnotatedKeypoint]: ...


class DetectionsError(ValueError):
    """Arrays that do not make a valid set of detections (the message names the array)."""


@dataclass(frozen=True, eq=False)
class Detections:
    """The detections of one frame of one camera (module docstring: shapes and meaning)."""

    class_ids: IntArray
    boxes_xyxy: FloatArray
    scores: FloatArray
    keypoints: FloatArray
    truth_ids: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        class_ids = np.asarray(self.class_ids)
        boxes = np.asarray(self.boxes_xyxy, dtype=np.float64)
        scores = np.asarray(self.scores, dtype=np.float64)
        keypoints = np.asarray(self.keypoints, dtype=np.float64)
        if class_ids.ndim != 1:
            raise DetectionsError(f"class_ids must have shape (N,), got {class_ids.shape}")
        count = len(class_ids)
        if count and not np.issubdtype(class_ids.dtype, np.integer):
            raise DetectionsError(f"class_ids must be integers, got {class_ids.dtype}")
        class_ids = class_ids.astype(np.int64)
        if boxes.shape != (count, 4):
            raise DetectionsError(f"boxes_xyxy must have shape ({count}, 4), got {boxes.shape}")
        if scores.shape != (count,):
            raise DetectionsError(f"scores must have shape ({count},), got {scores.shape}")
        if keypoints.ndim != 3 or keypoints.shape[0] != count or keypoints.shape[2] != 3:
            raise DetectionsError(
                f"keypoints must have shape ({count}, K, 3), got {keypoints.shape}"
            )
        for name, array in (("boxes_xyxy", boxes), ("scores", scores), ("keypoints", keypoints)):
            if not np.all(np.isfinite(array)):
                raise DetectionsError(f"{name} holds NaN or infinite values")
        if np.any(boxes[:, 2] < boxes[:, 0]) or np.any(boxes[:, 3] < boxes[:, 1]):
            raise DetectionsError("boxes_xyxy must have x0 <= x1 and y0 <= y1")
        if np.any((scores < 0) | (scores > 1)):
            raise DetectionsError("scores must lie in [0, 1]")
        confidence = keypoints[:, :, 2]
        if np.any((confidence < 0) | (confidence > 1)):
            raise DetectionsError("keypoint confidences must lie in [0, 1]")
        if np.any((class_ids < 0) | (class_ids >= len(CLASS_NAMES))):
            raise DetectionsError(f"class_ids must be in 0..{len(CLASS_NAMES) - 1}")
        if self.truth_ids is not None and len(self.truth_ids) != count:
            raise DetectionsError(f"truth_ids must have {count} entries, got {len(self.truth_ids)}")
        arrays: tuple[tuple[str, NDArray[np.generic]], ...] = (
            ("class_ids", class_ids),
            ("boxes_xyxy", boxes),
            ("scores", scores),
            ("keypoints", keypoints),
        )
        for name, given in arrays:
            frozen = given.copy()  # the caller's array may change later; ours never does
            frozen.setflags(write=False)
            object.__setattr__(self, name, frozen)

    def __len__(self) -> int:
        return len(self.class_ids)

    @property
    def keypoint_count(self) -> int:
        return int(self.keypoints.shape[1])

    @classmethod
    def empty(cls, keypoint_count: int = KEYPOINT_COUNT) -> Detections:
        return cls(
            np.zeros(0, dtype=np.int64),
            np.zeros((0, 4)),
            np.zeros(0),
            np.zeros((0, keypoint_count, 3)),
        )

    def select(self, index: Sequence[int] | NDArray[np.bool_] | NDArray[np.int64]) -> Detections:
        """The detections at ``index`` (a boolean mask or integer positions), in that order."""
        positions = np.arange(len(self))[np.asarray(index)] if len(self) else np.zeros(0, int)
        truth = None if self.truth_ids is None else tuple(self.truth_ids[i] for i in positions)
        return Detections(
            self.class_ids[positions],
            self.boxes_xyxy[positions],
            self.scores[positions],
            self.keypoints[positions],
            truth,
        )

    def of_class(self, class_id: int) -> Detections:
        return self.select(self.class_ids == class_id)

    @classmethod
    def from_annotations(
        cls,
        annotations: Iterable[AnnotatedObject],
        *,
        min_visibility: int = 2,
        keypoint_count: int = KEYPOINT_COUNT,
    ) -> Detections:
        """Detections from ``sim.annotate.Annotation`` values (the twin's 2-D ground truth).

        Typed structurally, so workers need not import the twin. Each annotation needs ``kind``
        ('crane' or 'door'), ``object_id``, ``box_px`` and ``keypoints`` (objects with ``x_px``,
        ``y_px``, ``visibility`` in 0, 1, 2, in the order of ``CRANE_KEYPOINTS`` /
        ``DOOR_KEYPOINTS``). A keypoint with visibility of at least
        ``min_visibility`` gets confidence 1, any other confidence 0 (default: only visible
        keypoints count; hidden and out-of-frame ones are not seen). Scores are 1.
        """
        rows = list(annotations)
        class_ids = np.zeros(len(rows), dtype=np.int64)
        boxes = np.zeros((len(rows), 4))
        keypoints = np.zeros((len(rows), keypoint_count, 3))
        truth: list[str] = []
        for i, annotation in enumerate(rows):
            kind = annotation.kind
            if kind not in CLASS_NAMES:
                raise DetectionsError(f"annotation {i}: unknown class {kind!r}")
            class_ids[i] = CLASS_NAMES.index(kind)
            boxes[i] = annotation.box_px
            marks = tuple(annotation.keypoints)
            if len(marks) > keypoint_count:
                raise DetectionsError(
                    f"annotation {i}: {len(marks)} keypoints, more than {keypoint_count} slots"
                )
            for j, mark in enumerate(marks):
                seen = int(mark.visibility) >= min_visibility
                keypoints[i, j] = (mark.x_px, mark.y_px, 1.0 if seen else 0.0)
            truth.append(str(annotation.object_id))
        return cls(class_ids, boxes, np.ones(len(rows)), keypoints, tuple(truth))
