"""Pose estimation, the paper's eq. 1 ``PE(F_t^c) = O_t^c``: a frame in, ``Detections`` out.

This module is the inference side (issue 4 item 1): it runs a pose model exported to ONNX with
ONNX Runtime on the CPU and decodes its output into the one validated ``Detections`` type. A
model's *layout* says what its output tensor means; each layout is a small pydantic model with
an ``input_problem`` and an ``output_problem`` check (run at load) and a ``decode`` method,
selected by the ``layout`` field of ``PoseEstimatorConfig`` (a discriminated union, after
frigate's detector plugins). Every model's input is ``images`` (batch, 3, H, W) float32 RGB / 255,
letterboxed to (H, W) (``letterbox``; a frame of the input's size goes in unscaled). The layouts
read today:

- ``"ultralytics"``: an Ultralytics YOLO-pose export without NMS. Input square, H = W = S;
  output ``output0`` (1, 4 + nc + 3k, A) with A = (S/8)^2 + (S/16)^2 + (S/32)^2 anchors; per
  anchor: box centre x, centre y, width, height in input pixels, nc class scores (already
  sigmoid, no objectness), then k keypoints as (x, y, visibility already sigmoid) in input
  pixels. ``decode_ultralytics_pose`` keeps each anchor's best class, thresholds it, runs
  class-aware greedy NMS (``non_max_suppression``, NumPy) and maps everything back through the
  letterbox;
- ``"ultralytics-nms"``: the same model exported with ``nms=True``: output (1, 300, 6 + 3k),
  rows (x0, y0, x1, y1, score, class, keypoints...) in input pixels, unused rows scored 0
  (``decode_ultralytics_pose_nms``);
- ``"forgetrace"``: the project's own model (``forgetrace train pose``:
  ``training.pose_model.ExportedPoseNet`` written by ``training.pose_train.export_onnx``). Input
  rectangular, fixed at export to the twin's frames (H 480, W 640, so a frame is not rescaled),
  batch dynamic; output (batch, 4 + nc + 3k, A) meaning per anchor exactly what
  ``"ultralytics"``'s does, but with A = (H/s)(W/s) anchors: the cells of one grid of stride
  s (8), row-major, each cell's class scores already zero unless a 3 x 3 local peak. Decoded by
  ``decode_ultralytics_pose`` too.

When ``PoseEstimatorConfig.layout`` is unset the model says what it is: its ONNX metadata
``forgetrace_layout`` (``LAYOUT_METADATA_KEY``) holds its layout as JSON, e.g. ``{"layout":
"forgetrace", "stride": 8, "class_count": 2, "keypoints_per_object": 3, "class_keypoints":
{"0": [0, 1, 2], "1": [1, 2]}}`` (``read_layout_metadata``); a model without it is read as
``"ultralytics"``. A set ``layout`` wins and the metadata is not read.

A model's k keypoints are placed in ``Detections``' keypoint slots by ``class_keypoints`` (model
class -> model keypoint index for each slot), taken from the config if it sets them, else from
the metadata's (read along with its layout), else ``DEFAULT_CLASS_KEYPOINTS``: the crane takes
keypoints 0, 1, 2 into slots 0, 1, 2 and the door keypoints 1, 2 into slots 0, 1, leaving slot 2
at confidence 0 (``workers.detections``). That is the layout of the project's YOLO-pose training
data (``sim.datasets``), which one ``kpt_shape`` forces on Ultralytics too: the door's two edges
are keypoints 1 and 2, keypoint 0 is padding; so a model trained on it with Ultralytics needs
no mapping either. A class missing from the mapping is dropped. Model class indices are
``Detections`` class ids (``CRANE`` = 0, ``DOOR`` = 1).

Errors (library errors are translated here, ``raise ... from``)::

    PoseError
    ├── PoseModelError      the model file cannot be used: missing, unreadable, its layout
    │                       metadata malformed, or its input or output is not what the layout
    │                       says (the message names the file)
    ├── PoseInputError      an image that is not (H, W, 3) uint8 (also a ValueError)
    ├── PoseOutputError     an output tensor that does not fit the layout (also a ValueError)
    └── PoseInferenceError  ONNX Runtime failed while running a loaded model
"""

from __future__ import annotations

import json
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Final, Literal, Protocol

import cv2
import numpy as np
import onnxruntime as ort
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, model_validator

from workers.detections import CLASS_NAMES, CRANE, DOOR, KEYPOINT_COUNT, Detections
from workers.tracking import iou_matrix

FloatArray = NDArray[np.float64]
Float32Array = NDArray[np.float32]
IntArray = NDArray[np.int64]
UInt8Array = NDArray[np.uint8]

PAD_VALUE: Final = 114
"""Grey of the letterbox padding (Ultralytics' value)."""
MAX_NMS_CANDIDATES: Final = 30_000
"""At most this many candidates (best scores first) enter NMS (Ultralytics' ``max_nms``)."""
DEFAULT_CLASS_KEYPOINTS: Final[Mapping[int, tuple[int, ...]]] = {
    CRANE: (0, 1, 2),
    DOOR: (1, 2),
}
LAYOUT_METADATA_KEY: Final = "forgetrace_layout"
"""The ONNX ``metadata_props`` key holding a model's layout as JSON (module docstring)."""


class PoseError(Exception):
    """Base of this module's errors (module docstring: the tree)."""


class PoseModelError(PoseError):
    """A model file that cannot be used; the message names the file and what is wrong."""


class PoseInputError(PoseError, ValueError):
    """An image that is not an (H, W, 3) uint8 RGB array."""


class PoseOutputError(PoseError, ValueError):
    """An output tensor that does not fit the layout it is decoded with."""


class PoseInferenceError(PoseError):
    """ONNX Runtime failed while running a loaded model."""


# --- letterbox ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class LetterboxTransform:
    """How ``letterbox`` placed an image in the model's input.

    Input pixel = image pixel x ``scale`` + pad, so image pixel = (input pixel - pad) / ``scale``.
    """

    scale: float
    pad_x: float
    pad_y: float
    image_width: int
    image_height: int

    def to_image(self, points: ArrayLike) -> FloatArray:
        """(..., 2) input-pixel (x, y) -> the same points in original-image pixels."""
        p = np.asarray(points, dtype=np.float64)
        result: FloatArray = (p - np.array([self.pad_x, self.pad_y])) / self.scale
        return result

    def to_input(self, points: ArrayLike) -> FloatArray:
        """(..., 2) original-image pixel (x, y) -> input pixels (the inverse of ``to_image``)."""
        p = np.asarray(points, dtype=np.float64)
        result: FloatArray = p * self.scale + np.array([self.pad_x, self.pad_y])
        return result

    def clip_to_image(self, points: ArrayLike) -> FloatArray:
        """(..., 2) image-pixel (x, y) clipped to [0, width] x [0, height]."""
        p = np.asarray(points, dtype=np.float64)
        result: FloatArray = np.clip(p, 0.0, [float(self.image_width), float(self.image_height)])
        return result


def _check_image(image: object) -> UInt8Array:
    array = np.asarray(image)
    if array.ndim != 3 or array.shape[2] != 3 or array.shape[0] == 0 or array.shape[1] == 0:
        raise PoseInputError(f"image must have shape (H, W, 3) with H, W > 0, got {array.shape}")
    if array.dtype != np.uint8:
        raise PoseInputError(f"image must be uint8 RGB, got {array.dtype}")
    return array


def letterbox(
    image: ArrayLike, size: int | tuple[int, int]
) -> tuple[Float32Array, LetterboxTransform]:
    """(H, W, 3) uint8 RGB -> ((1, 3, h, w) float32 in [0, 1], its ``LetterboxTransform``).

    ``size`` is the model's input: an int S for S x S, or (h, w) = (height, width). Ultralytics'
    letterbox: scale by min(h / H, w / W) keeping the aspect ratio (bilinear), centre the
    result and pad with grey ``PAD_VALUE`` (left and top pads rounded down). An image already
    of the input's size goes in as it is (scale 1, no padding).
    """
    array = _check_image(image)
    input_height, input_width = (size, size) if isinstance(size, int) else size
    if input_height < 1 or input_width < 1:
        raise ValueError(f"letterbox size must be positive, got {size}")
    height, width = array.shape[:2]
    scale = min(input_height / height, input_width / width)
    new_width = max(1, min(input_width, round(width * scale)))
    new_height = max(1, min(input_height, round(height * scale)))
    pad_x = (input_width - new_width) // 2
    pad_y = (input_height - new_height) // 2
    resized: NDArray[np.generic] = array
    if (new_width, new_height) != (width, height):
        resized = cv2.resize(array, (new_width, new_height), interpolation=cv2.INTER_LINEAR)
    canvas = np.full((input_height, input_width, 3), PAD_VALUE, dtype=np.uint8)
    canvas[pad_y : pad_y + new_height, pad_x : pad_x + new_width] = resized
    tensor = np.ascontiguousarray(canvas.transpose(2, 0, 1)[None], dtype=np.float32) / 255.0
    transform = LetterboxTransform(scale, float(pad_x), float(pad_y), width, height)
    return tensor.astype(np.float32), transform


# --- NMS and decoders --------------------------------------------------------------------------


def non_max_suppression(
    boxes_xyxy: ArrayLike,
    scores: ArrayLike,
    class_ids: ArrayLike,
    iou_threshold: float,
    max_detections: int | None = None,
) -> IntArray:
    """Greedy class-aware NMS: the positions of the boxes kept, best score first.

    ``boxes_xyxy`` (N, 4), ``scores`` (N,), ``class_ids`` (N,). In order of decreasing score
    (ties: lower position first), a box is kept unless a box already kept of the same class
    overlaps it with IoU above ``iou_threshold``; boxes of different classes never suppress each
    other. Stops after ``max_detections`` kept boxes.
    """
    boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    score = np.asarray(scores, dtype=np.float64).reshape(-1)
    classes = np.asarray(class_ids).reshape(-1)
    if not len(boxes) == len(score) == len(classes):
        raise ValueError(
            f"boxes, scores and class_ids differ in length: "
            f"{len(boxes)}, {len(score)}, {len(classes)}"
        )
    limit = len(boxes) if max_detections is None else max_detections
    order = np.argsort(-score, kind="stable")
    suppressed = np.zeros(len(boxes), dtype=bool)
    keep: list[int] = []
    for position, index in enumerate(order):
        if len(keep) >= limit:
            break
        if suppressed[index]:
            continue
        keep.append(int(index))
        rest = order[position + 1 :]
        rest = rest[~suppressed[rest] & (classes[rest] == classes[index])]
        if len(rest):
            overlap = iou_matrix(boxes[index : index + 1], boxes[rest])[0]
            suppressed[rest[overlap > iou_threshold]] = True
    return np.asarray(keep, dtype=np.int64)


def _check_class_keypoints(
    class_keypoints: Mapping[int, Sequence[int]], model_keypoints: int | None, keypoint_count: int
) -> None:
    """``PoseOutputError`` unless the mapping fits (``model_keypoints`` None: not known yet)."""
    for class_id, slots in class_keypoints.items():
        if not 0 <= class_id < len(CLASS_NAMES):
            raise PoseOutputError(
                f"class_keypoints: class {class_id} is not in 0..{len(CLASS_NAMES) - 1}"
            )
        if len(slots) > keypoint_count:
            raise PoseOutputError(
                f"class_keypoints: class {class_id} fills {len(slots)} slots, "
                f"Detections has {keypoint_count}"
            )
        for index in slots:
            if index < 0:
                raise PoseOutputError(f"class_keypoints: class {class_id} reads keypoint {index}")
            if model_keypoints is not None and index >= model_keypoints:
                raise PoseOutputError(
                    f"class_keypoints: class {class_id} reads keypoint {index}, "
                    f"the output has {model_keypoints} keypoints"
                )


def _to_detections(
    class_ids: IntArray,
    boxes_input: FloatArray,
    scores: FloatArray,
    model_keypoints: FloatArray,
    transform: LetterboxTransform,
    class_keypoints: Mapping[int, Sequence[int]],
    keypoint_count: int,
) -> Detections:
    """Input-pixel boxes (N, 4) and keypoints (N, k, 3) -> clipped image-pixel ``Detections``."""
    count = len(class_ids)
    corners = transform.clip_to_image(transform.to_image(boxes_input.reshape(count, 2, 2)))
    boxes = corners.reshape(count, 4)
    slots = np.zeros((count, keypoint_count, 3))
    for class_id, indices in class_keypoints.items():
        rows = np.flatnonzero(class_ids == class_id)
        if not len(rows) or not len(indices):
            continue
        chosen = model_keypoints[rows][:, list(indices)]
        slots[rows, : len(indices), :2] = transform.clip_to_image(
            transform.to_image(chosen[..., :2])
        )
        slots[rows, : len(indices), 2] = np.clip(chosen[..., 2], 0.0, 1.0)
    return Detections(class_ids, boxes, np.clip(scores, 0.0, 1.0), slots)


def decode_ultralytics_pose(
    output: ArrayLike,
    transform: LetterboxTransform,
    *,
    class_count: int,
    conf_threshold: float,
    iou_threshold: float,
    max_detections: int,
    class_keypoints: Mapping[int, Sequence[int]] = DEFAULT_CLASS_KEYPOINTS,
    keypoint_count: int = KEYPOINT_COUNT,
) -> Detections:
    """Ultralytics YOLO-pose output (1, 4 + nc + 3k, A) -> ``Detections`` in image pixels.

    Per anchor: the best of the ``class_count`` class scores; kept if above ``conf_threshold``
    and its class is in ``class_keypoints``; (cx, cy, w, h) -> (x0, y0, x1, y1); class-aware
    NMS at ``iou_threshold``, at most ``max_detections``; boxes and keypoints mapped back
    through ``transform`` and clipped to the image. Anchors with non-finite values are dropped.
    """
    out = np.asarray(output, dtype=np.float64)
    if out.ndim != 3 or out.shape[0] != 1:
        raise PoseOutputError(f"expected an output of shape (1, 4+nc+3k, A), got {out.shape}")
    extra = out.shape[1] - 4 - class_count
    if class_count < 1 or extra < 0 or extra % 3:
        raise PoseOutputError(
            f"output has {out.shape[1]} channels: not 4 + {class_count} classes + 3 x k keypoints"
        )
    model_keypoints = extra // 3
    _check_class_keypoints(class_keypoints, model_keypoints, keypoint_count)
    rows = out[0].T  # (A, C)
    class_scores = rows[:, 4 : 4 + class_count]
    best = np.argmax(class_scores, axis=1) if len(rows) else np.zeros(0, dtype=np.int64)
    score = class_scores[np.arange(len(rows)), best]
    wanted = np.asarray(list(class_keypoints), dtype=np.int64)
    candidate = (score > conf_threshold) & np.isin(best, wanted) & np.all(np.isfinite(rows), axis=1)
    index = np.flatnonzero(candidate)
    if len(index) > MAX_NMS_CANDIDATES:
        index = index[np.argsort(-score[index], kind="stable")[:MAX_NMS_CANDIDATES]]
    centre = rows[index, 0:2]
    half = np.clip(rows[index, 2:4], 0.0, None) / 2
    boxes = np.concatenate([centre - half, centre + half], axis=1)
    chosen = non_max_suppression(boxes, score[index], best[index], iou_threshold, max_detections)
    kept = index[chosen]
    boxes = boxes[chosen]
    keypoints = rows[kept, 4 + class_count :].reshape(len(kept), model_keypoints, 3)
    return _to_detections(
        best[kept].astype(np.int64),
        boxes,
        score[kept],
        keypoints,
        transform,
        class_keypoints,
        keypoint_count,
    )


def decode_ultralytics_pose_nms(
    output: ArrayLike,
    transform: LetterboxTransform,
    *,
    conf_threshold: float,
    max_detections: int,
    class_keypoints: Mapping[int, Sequence[int]] = DEFAULT_CLASS_KEYPOINTS,
    keypoint_count: int = KEYPOINT_COUNT,
) -> Detections:
    """Ultralytics YOLO-pose ``nms=True`` output (1, R, 6 + 3k) -> ``Detections`` in image px.

    Rows: (x0, y0, x1, y1, score, class, k x (x, y, visibility)) in input pixels, NMS already
    done. Keeps rows scored above ``conf_threshold`` whose class is in ``class_keypoints``, best
    first, at most ``max_detections``; maps them back through ``transform`` and clips them.
    """
    out = np.asarray(output, dtype=np.float64)
    if out.ndim != 3 or out.shape[0] != 1:
        raise PoseOutputError(f"expected an output of shape (1, R, 6+3k), got {out.shape}")
    extra = out.shape[2] - 6
    if extra < 0 or extra % 3:
        raise PoseOutputError(f"output rows have {out.shape[2]} values: not 6 + 3 x k keypoints")
    model_keypoints = extra // 3
    _check_class_keypoints(class_keypoints, model_keypoints, keypoint_count)
    rows = out[0]
    finite = np.all(np.isfinite(rows), axis=1)
    classes = np.where(finite, np.rint(np.nan_to_num(rows[:, 5], nan=-1.0)), -1).astype(np.int64)
    wanted = np.asarray(list(class_keypoints), dtype=np.int64)
    keep = np.flatnonzero(finite & (rows[:, 4] > conf_threshold) & np.isin(classes, wanted))
    keep = keep[np.argsort(-rows[keep, 4], kind="stable")][:max_detections]
    corners = rows[keep, 0:4]
    boxes = np.concatenate(
        [np.minimum(corners[:, :2], corners[:, 2:]), np.maximum(corners[:, :2], corners[:, 2:])],
        axis=1,
    )
    keypoints = rows[keep, 6:].reshape(len(keep), model_keypoints, 3)
    return _to_detections(
        classes[keep], boxes, rows[keep, 4], keypoints, transform, class_keypoints, keypoint_count
    )


# --- layouts and configuration -----------------------------------------------------------------

Dim = int | str | None
"""An ONNX tensor dimension as ONNX Runtime reports it: an int, or a name / None if dynamic."""


class _Layout(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _square_problem(height: int, width: int) -> str | None:
    # Ultralytics' anchor count is checked for an S x S input only, so a rectangular export
    # would load with its anchors unchecked: refuse it until one is needed
    return None if height == width else f"is {height}x{width}, expected square"


class _RawPoseLayout(_Layout, ABC):
    """What the layouts whose output is Ultralytics' raw (1, 4 + nc + 3k, A) share."""

    class_count: int = Field(2, ge=1, description="nc, the model's class count")
    keypoints_per_object: int = Field(3, ge=1, description="k, the model's keypoint count")
    iou_threshold: float = Field(0.7, ge=0.0, le=1.0, description="NMS IoU threshold")

    @property
    def output_channels(self) -> int:
        return 4 + self.class_count + 3 * self.keypoints_per_object

    @abstractmethod
    def _anchor_problem(self, anchors: int, input_shape: tuple[int, int]) -> str | None: ...

    def output_problem(self, shape: Sequence[Dim], input_shape: tuple[int, int]) -> str | None:
        """What is wrong with an output of ``shape`` for this layout and an input of
        ``input_shape`` (height, width), or None if it fits."""
        if len(shape) != 3:
            return f"has rank {len(shape)}, expected 3: (batch, 4+nc+3k, anchors)"
        channels, anchors = shape[1], shape[2]
        if isinstance(channels, int) and channels != self.output_channels:
            return (
                f"has {channels} channels, expected {self.output_channels} "
                f"(4 box + {self.class_count} classes + 3 x {self.keypoints_per_object} keypoints)"
            )
        if isinstance(anchors, int):
            return self._anchor_problem(anchors, input_shape)
        return None

    def decode(
        self,
        output: ArrayLike,
        transform: LetterboxTransform,
        *,
        conf_threshold: float,
        max_detections: int,
        class_keypoints: Mapping[int, Sequence[int]],
    ) -> Detections:
        return decode_ultralytics_pose(
            output,
            transform,
            class_count=self.class_count,
            conf_threshold=conf_threshold,
            iou_threshold=self.iou_threshold,
            max_detections=max_detections,
            class_keypoints=class_keypoints,
        )


def _anchor_count(size: int) -> int:
    return sum((size // stride) ** 2 for stride in (8, 16, 32))


class UltralyticsPoseLayout(_RawPoseLayout):
    """Ultralytics YOLO-pose export without NMS: square input, output (1, 4 + nc + 3k, A)."""

    layout: Literal["ultralytics"] = "ultralytics"

    def input_problem(self, height: int, width: int) -> str | None:
        """What is wrong with a (height, width) input for this layout, or None if it fits."""
        return _square_problem(height, width)

    def _anchor_problem(self, anchors: int, input_shape: tuple[int, int]) -> str | None:
        size = input_shape[0]
        expected = _anchor_count(size)
        if size % 32 == 0 and anchors != expected:
            return f"has {anchors} anchors, expected {expected} for input size {size}"
        return None


class ForgetracePoseLayout(_RawPoseLayout):
    """The project's own model (module docstring): (H, W) input, output (1, 4 + nc + 3k, A)
    with A = (H / stride)(W / stride)."""

    layout: Literal["forgetrace"] = "forgetrace"
    stride: int = Field(8, ge=1, description="the output grid's cell size in input pixels")
    # Ultralytics' 0.7: after the model's 3 x 3 peak test few duplicates reach NMS, and a lower
    # threshold would merge the two cranes where one hangs behind the other in a long view.
    iou_threshold: float = Field(0.7, ge=0.0, le=1.0, description="NMS IoU threshold")

    def input_problem(self, height: int, width: int) -> str | None:
        """What is wrong with a (height, width) input for this layout, or None if it fits."""
        if height % self.stride or width % self.stride:
            return f"is {height}x{width}, expected both sides multiples of the stride {self.stride}"
        return None

    def _anchor_problem(self, anchors: int, input_shape: tuple[int, int]) -> str | None:
        height, width = input_shape
        expected = (height // self.stride) * (width // self.stride)
        if anchors != expected:
            return (
                f"has {anchors} anchors, expected {expected} = "
                f"({height} / {self.stride}) x ({width} / {self.stride}) cells"
            )
        return None


class UltralyticsNmsPoseLayout(_Layout):
    """Ultralytics YOLO-pose export with ``nms=True``: square input, output (1, 300, 6 + 3k)."""

    layout: Literal["ultralytics-nms"] = "ultralytics-nms"
    keypoints_per_object: int = Field(3, ge=1, description="k, the model's keypoint count")

    @property
    def row_length(self) -> int:
        return 6 + 3 * self.keypoints_per_object

    def input_problem(self, height: int, width: int) -> str | None:
        """What is wrong with a (height, width) input for this layout, or None if it fits."""
        return _square_problem(height, width)

    def output_problem(self, shape: Sequence[Dim], input_shape: tuple[int, int]) -> str | None:
        """What is wrong with an output of ``shape`` for this layout, or None if it fits."""
        if len(shape) != 3:
            return f"has rank {len(shape)}, expected 3: (batch, detections, 6+3k)"
        length = shape[2]
        if isinstance(length, int) and length != self.row_length:
            return (
                f"has rows of {length} values, expected {self.row_length} "
                f"(6 + 3 x {self.keypoints_per_object} keypoints)"
            )
        return None

    def decode(
        self,
        output: ArrayLike,
        transform: LetterboxTransform,
        *,
        conf_threshold: float,
        max_detections: int,
        class_keypoints: Mapping[int, Sequence[int]],
    ) -> Detections:
        return decode_ultralytics_pose_nms(
            output,
            transform,
            conf_threshold=conf_threshold,
            max_detections=max_detections,
            class_keypoints=class_keypoints,
        )


PoseLayout = Annotated[
    UltralyticsPoseLayout | UltralyticsNmsPoseLayout | ForgetracePoseLayout,
    Field(discriminator="layout"),
]
"""The output layouts this module decodes; a new model format is one more member."""

ClassKeypoints = dict[int, tuple[int, ...]]
"""Model class -> the model keypoint index for each ``Detections`` keypoint slot."""

_LAYOUT: Final[TypeAdapter[PoseLayout]] = TypeAdapter(PoseLayout)
_CLASS_KEYPOINTS: Final[TypeAdapter[ClassKeypoints]] = TypeAdapter(ClassKeypoints)


def _validation_summary(exc: ValidationError) -> str:
    return "; ".join(
        f"{'.'.join(str(part) for part in error['loc']) or 'value'}: {error['msg']}"
        for error in exc.errors()
    )


def read_layout_metadata(text: str) -> tuple[PoseLayout, ClassKeypoints | None]:
    """A ``LAYOUT_METADATA_KEY`` value -> (its layout, its ``class_keypoints`` or None).

    ``text`` is a JSON object: a ``PoseLayout`` (``layout`` names the member) plus an optional
    ``class_keypoints`` (class, as a string, -> keypoint indices), checked against the layout's
    keypoint count. Raises ``ValueError`` saying what is wrong.
    """
    try:
        fields: Any = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"is not JSON ({exc}): {text[:80]!r}") from exc
    if not isinstance(fields, dict):
        raise ValueError(f"is not a JSON object: {text[:80]!r}")
    layout_fields = {key: value for key, value in fields.items() if key != "class_keypoints"}
    try:
        layout = _LAYOUT.validate_python(layout_fields)
    except ValidationError as exc:
        raise ValueError(f"is not a layout: {_validation_summary(exc)}") from exc
    if "class_keypoints" not in fields:
        return layout, None
    try:
        class_keypoints = _CLASS_KEYPOINTS.validate_python(fields["class_keypoints"])
    except ValidationError as exc:
        raise ValueError(
            f"has class_keypoints that are not class -> keypoint indices: "
            f"{_validation_summary(exc)}"
        ) from exc
    try:
        _check_class_keypoints(class_keypoints, layout.keypoints_per_object, KEYPOINT_COUNT)
    except PoseOutputError as exc:
        raise ValueError(f"does not fit its layout: {exc}") from exc
    return layout, class_keypoints


InputSide = Annotated[int, Field(ge=32)]


class PoseEstimatorConfig(BaseModel):
    """Which ONNX pose model to run and how to read it."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    path: Path = Field(description="the .onnx file")
    layout: PoseLayout | None = Field(
        None,
        description="what the model's output means; unset: the model's forgetrace_layout "
        "metadata, or 'ultralytics' if it has none",
    )
    input_size: int | None = Field(
        None,
        ge=32,
        description="square input size S, for a model whose spatial axes are dynamic",
    )
    input_shape: tuple[InputSide, InputSide] | None = Field(
        None,
        description="input (height, width), for a model whose spatial axes are dynamic; "
        "instead of input_size",
    )
    input_name: str = Field("images", description="the model's image input")
    conf_threshold: float = Field(0.25, ge=0.0, le=1.0, description="minimum detection score")
    max_detections: int = Field(100, ge=1, description="most detections kept per frame")
    class_keypoints: ClassKeypoints | None = Field(
        None,
        description="model class -> model keypoint index for each Detections keypoint slot; "
        "unset: the metadata's if the layout is read from it, else DEFAULT_CLASS_KEYPOINTS",
    )
    intra_op_threads: int = Field(1, ge=1, description="ONNX Runtime intra-op threads")

    @model_validator(mode="after")
    def _check(self) -> PoseEstimatorConfig:
        if self.input_size is not None and self.input_shape is not None:
            raise ValueError("set input_size or input_shape, not both")
        if self.class_keypoints is not None:
            # with the layout unset, the model's keypoint count is known only at load
            model_keypoints = None if self.layout is None else self.layout.keypoints_per_object
            try:
                _check_class_keypoints(self.class_keypoints, model_keypoints, KEYPOINT_COUNT)
            except PoseOutputError as exc:
                raise ValueError(str(exc)) from exc
        return self

    @property
    def requested_input_shape(self) -> tuple[int, int] | None:
        """(height, width) from ``input_size`` or ``input_shape``; None if neither is set."""
        if self.input_size is not None:
            return (self.input_size, self.input_size)
        return self.input_shape


# --- the estimator -----------------------------------------------------------------------------


class PoseEstimator(Protocol):
    """What the perception pipeline needs of a pose estimator."""

    def detect(self, image: ArrayLike) -> Detections: ...

    def detect_batch(self, images: Sequence[ArrayLike]) -> list[Detections]: ...


def _shape_text(height: int, width: int) -> str:
    return str(height) if height == width else f"{height}x{width}"


class OnnxPoseEstimator:
    """A pose model in ONNX run by ONNX Runtime on the CPU; checked and warmed up at load.

    ``layout`` and ``class_keypoints`` are the ones in use: the config's, or the model's
    metadata's (module docstring). ``input_shape`` is the model's input (height, width),
    ``input_size`` its side if square (else None).

    Raises ``PoseModelError`` (naming the file) when the file is missing or unreadable, when its
    ``LAYOUT_METADATA_KEY`` metadata is needed and malformed, when ``class_keypoints`` do not fit
    the layout, when its input is not ``input_name`` of shape (batch, 3, H, W) float32 with
    batch 1 or dynamic, when H and W are dynamic and neither ``input_size`` nor ``input_shape``
    is set (or fixed and different from them), when the layout refuses (H, W) (the Ultralytics
    layouts take only square inputs), or when its output does not fit the layout (checked on the
    declared shape and again on the warm-up's output).
    """

    def __init__(self, config: PoseEstimatorConfig) -> None:
        self.config = config
        self.path = config.path
        if not self.path.is_file():
            raise PoseModelError(f"pose model {self.path}: no such file")
        options = ort.SessionOptions()
        options.intra_op_num_threads = config.intra_op_threads
        options.inter_op_num_threads = 1
        options.log_severity_level = 3
        try:
            self._session = ort.InferenceSession(
                str(self.path), sess_options=options, providers=["CPUExecutionProvider"]
            )
        except Exception as exc:  # ONNX Runtime raises its own pybind error types
            raise PoseModelError(f"pose model {self.path}: cannot be loaded: {exc}") from exc
        self.layout: PoseLayout
        self.class_keypoints: ClassKeypoints
        self.layout, self.class_keypoints = self._resolve_layout()
        self.input_shape: tuple[int, int]
        self.input_shape, self.dynamic_batch = self._check_input()
        outputs = self._session.get_outputs()
        if not outputs:
            raise PoseModelError(f"pose model {self.path}: has no outputs")
        self._output_name: str = outputs[0].name
        self._check_output(list(outputs[0].shape))
        self._warm_up()

    @property
    def input_size(self) -> int | None:
        """The side S of a square input; None for a rectangular one (``input_shape``)."""
        height, width = self.input_shape
        return height if height == width else None

    def _fail(self, problem: str) -> PoseModelError:
        return PoseModelError(f"pose model {self.path}: {problem}")

    def _resolve_layout(self) -> tuple[PoseLayout, ClassKeypoints]:
        layout = self.config.layout
        class_keypoints = self.config.class_keypoints
        if layout is None:
            try:
                metadata = self._session.get_modelmeta().custom_metadata_map
            except Exception as exc:  # ONNX Runtime raises its own pybind error types
                raise self._fail(f"cannot read its metadata: {exc}") from exc
            text = metadata.get(LAYOUT_METADATA_KEY)
            if text is None:
                layout = UltralyticsPoseLayout()
            else:
                try:
                    layout, from_model = read_layout_metadata(text)
                except ValueError as exc:
                    raise self._fail(f"metadata {LAYOUT_METADATA_KEY!r} {exc}") from exc
                if class_keypoints is None:
                    class_keypoints = from_model
        if class_keypoints is None:
            class_keypoints = dict(DEFAULT_CLASS_KEYPOINTS)
        try:
            _check_class_keypoints(class_keypoints, layout.keypoints_per_object, KEYPOINT_COUNT)
        except PoseOutputError as exc:
            raise self._fail(str(exc)) from exc
        return layout, class_keypoints

    def _requested_text(self) -> str:
        if self.config.input_size is not None:
            return f"input_size {self.config.input_size}"
        return f"input_shape {self.config.input_shape}"

    def _check_input(self) -> tuple[tuple[int, int], bool]:
        inputs = self._session.get_inputs()
        names = [i.name for i in inputs]
        if len(inputs) != 1 or names[0] != self.config.input_name:
            raise self._fail(f"expected one input {self.config.input_name!r}, got {names}")
        shape: list[Dim] = list(inputs[0].shape)
        if inputs[0].type != "tensor(float)":
            raise self._fail(f"input {names[0]!r} is {inputs[0].type}, expected tensor(float)")
        if len(shape) != 4:
            raise self._fail(f"input {names[0]!r} has rank {len(shape)}, expected 4: (1, 3, H, W)")
        batch, channels, height, width = shape
        if isinstance(batch, int) and batch != 1:
            raise self._fail(f"input {names[0]!r} has fixed batch {batch}, expected 1 or dynamic")
        if channels != 3:
            raise self._fail(f"input {names[0]!r} has {channels} channels, expected 3 (RGB)")
        requested = self.config.requested_input_shape
        if isinstance(height, int) and isinstance(width, int):
            if requested is not None and requested != (height, width):
                raise self._fail(
                    f"input {names[0]!r} is fixed at {_shape_text(height, width)}, "
                    f"config asks for {self._requested_text()}"
                )
            input_shape = (height, width)
        elif isinstance(height, int) or isinstance(width, int):
            raise self._fail(f"input {names[0]!r} mixes fixed and dynamic spatial axes: {shape}")
        elif requested is None:
            raise self._fail(
                f"input {names[0]!r} has dynamic spatial axes {shape}; "
                "set input_size (square) or input_shape (height, width)"
            )
        else:
            input_shape = requested
        problem = self.layout.input_problem(*input_shape)
        if problem is not None:
            raise self._fail(f"input {names[0]!r} {problem} (layout {self.layout.layout!r})")
        return input_shape, not isinstance(batch, int)

    def _check_output(self, shape: Sequence[Dim]) -> None:
        problem = self.layout.output_problem(shape, self.input_shape)
        if problem is not None:
            raise self._fail(f"output {self._output_name!r} {problem}")

    def _run(self, tensor: Float32Array) -> FloatArray:
        try:
            result = self._session.run([self._output_name], {self.config.input_name: tensor})
        except Exception as exc:  # ONNX Runtime raises its own pybind error types
            raise PoseInferenceError(f"pose model {self.path}: inference failed: {exc}") from exc
        output: FloatArray = np.asarray(result[0], dtype=np.float64)
        return output

    def _warm_up(self) -> None:
        tensor = np.zeros((1, 3, *self.input_shape), dtype=np.float32)
        try:
            output = self._run(tensor)
        except PoseInferenceError as exc:
            raise self._fail(f"warm-up inference failed: {exc.__cause__}") from exc
        self._check_output(output.shape)
        if output.shape[0] != 1:
            raise self._fail(f"output {self._output_name!r} has batch {output.shape[0]} for 1")

    def _decode(self, output: FloatArray, transform: LetterboxTransform) -> Detections:
        return self.layout.decode(
            output,
            transform,
            conf_threshold=self.config.conf_threshold,
            max_detections=self.config.max_detections,
            class_keypoints=self.class_keypoints,
        )

    def detect(self, image: ArrayLike) -> Detections:
        """One (H, W, 3) uint8 RGB frame -> its detections in image pixels."""
        tensor, transform = letterbox(image, self.input_shape)
        return self._decode(self._run(tensor), transform)

    def detect_batch(self, images: Sequence[ArrayLike]) -> list[Detections]:
        """Several frames -> their detections: one run if the batch axis is dynamic, else a loop."""
        if not self.dynamic_batch or len(images) <= 1:
            return [self.detect(image) for image in images]
        boxed = [letterbox(image, self.input_shape) for image in images]
        output = self._run(np.concatenate([tensor for tensor, _ in boxed], axis=0))
        if output.shape[0] != len(images):
            raise PoseInferenceError(
                f"pose model {self.path}: {len(images)} images gave a batch of {output.shape[0]}"
            )
        return [self._decode(output[i : i + 1], t) for i, (_, t) in enumerate(boxed)]
