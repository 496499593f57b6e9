"""What the Celery tasks carry: images, detections and activity decisions as plain JSON.

The broker speaks JSON only (``accept_content = ["json"]``: no pickle from the network), so the
heavy arguments are encoded here, once, for both sides:

- Images (frames, and view clips as their frames stacked one above the other) travel as PNG,
  base64 in a string. PNG is lossless: the worker sees exactly the pixels the ingest process
  decoded, so the distributed mode computes what the embedded mode computes, bit for bit, and
  its facts carry the same ids. JPEG would be 3-5 times smaller but changes pixels, hence
  detections, hence t_act and the fact ids; raw numpy bytes would be lossless but 8 times larger
  (a 640 x 480 twin frame is 900 kB raw, about 110 kB as PNG at compression level 1, encoded in
  under 20 ms).
- ``Detections`` travel as lists of floats. Python's JSON writes a float's shortest repr, which
  reads back to the same double, so boxes and keypoints come back exact (the pipeline matches a
  track's keypoints to its detection by equality, ``workers.pipeline.matched_box``).
- ``ActivityDecision`` travels as its fields.

Pure: numpy and OpenCV's codecs, no I/O. ``PayloadError`` names what is malformed.
"""

from __future__ import annotations

import base64
import binascii
from collections.abc import Mapping, Sequence
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from workers.activity import ActivityDecision
from workers.detections import Detections, DetectionsError

PNG_COMPRESSION = 1
"""zlib level 1: nearly the size of level 9 on camera images at a fraction of the time."""

Image = NDArray[np.uint8]


class PayloadError(ValueError):
    """A task argument or result that is not what the other side sends; names the part."""


def encode_image(image: Image) -> str:
    """(H, W, 3) uint8 -> base64 PNG (channel order kept as given)."""
    array = np.ascontiguousarray(image)
    if array.ndim != 3 or array.shape[2] != 3 or array.dtype != np.uint8:
        raise PayloadError(f"an image is (H, W, 3) uint8, not {array.shape} {array.dtype}")
    ok, png = cv2.imencode(".png", array, [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION])
    if not ok:
        raise PayloadError(f"OpenCV could not encode a {array.shape} image as PNG")
    return base64.b64encode(png.tobytes()).decode("ascii")


def decode_image(text: object) -> Image:
    """The inverse of ``encode_image``."""
    if not isinstance(text, str):
        raise PayloadError(f"an image is a base64 PNG string, not {type(text).__name__}")
    try:
        raw = base64.b64decode(text.encode("ascii"), validate=True)
    except (binascii.Error, UnicodeEncodeError) as exc:
        raise PayloadError(f"an image is not base64: {exc}") from exc
    image = cv2.imdecode(np.frombuffer(raw, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise PayloadError("an image is not a 3-channel 8-bit PNG")
    decoded: Image = np.asarray(image, dtype=np.uint8)
    return decoded


def encode_clip(clip: Image) -> dict[str, Any]:
    """A (T, S, S, 3) uint8 view clip -> its frames stacked into one PNG, with T."""
    if clip.ndim != 4 or clip.shape[3] != 3 or clip.dtype != np.uint8:
        raise PayloadError(f"a view clip is (T, S, S, 3) uint8, not {clip.shape} {clip.dtype}")
    frames, height, width, _ = clip.shape
    return {"frames": frames, "png": encode_image(clip.reshape(frames * height, width, 3))}


def decode_clip(payload: object) -> Image:
    """The inverse of ``encode_clip``."""
    if not isinstance(payload, Mapping) or not isinstance(payload.get("frames"), int):
        raise PayloadError("a view clip is {'frames': T, 'png': ...}")
    frames: int = payload["frames"]
    stacked = decode_image(payload.get("png"))
    if frames < 1 or stacked.shape[0] % frames:
        raise PayloadError(f"a view clip of {stacked.shape[0]} rows is not {frames} frames")
    return stacked.reshape(frames, stacked.shape[0] // frames, stacked.shape[1], 3)


def detections_to_json(detections: Detections) -> dict[str, Any]:
    """One frame's detections as lists (``truth_ids`` never travel: models do not set them)."""
    return {
        "class_ids": detections.class_ids.tolist(),
        "boxes_xyxy": detections.boxes_xyxy.tolist(),
        "scores": detections.scores.tolist(),
        "keypoints": detections.keypoints.tolist(),
        "keypoint_slots": int(detections.keypoints.shape[1]),
    }


def detections_from_json(payload: object) -> Detections:
    """The inverse of ``detections_to_json``; ``PayloadError`` if the arrays do not fit."""
    if not isinstance(payload, Mapping):
        raise PayloadError(f"detections are a JSON object, not {type(payload).__name__}")
    try:
        count = len(payload["class_ids"])
        slots = int(payload["keypoint_slots"])
        keypoints = np.asarray(payload["keypoints"], dtype=np.float64)
        return Detections(
            class_ids=np.asarray(payload["class_ids"], dtype=np.int64),
            boxes_xyxy=np.asarray(payload["boxes_xyxy"], dtype=np.float64).reshape(count, 4),
            scores=np.asarray(payload["scores"], dtype=np.float64),
            keypoints=keypoints.reshape(count, slots, 3),
        )
    except (KeyError, TypeError, ValueError, DetectionsError) as exc:
        raise PayloadError(f"detections: {exc}") from exc


def decision_to_json(decision: ActivityDecision) -> dict[str, Any]:
    return {
        "activity": decision.activity,
        "confidence": decision.confidence,
        "probabilities": dict(decision.probabilities),
        "views": [dict(view) for view in decision.views],
    }


def decision_from_json(payload: object) -> ActivityDecision:
    """The inverse of ``decision_to_json``."""
    if not isinstance(payload, Mapping):
        raise PayloadError(f"a decision is a JSON object, not {type(payload).__name__}")
    try:
        return ActivityDecision(
            activity=str(payload["activity"]),
            confidence=float(payload["confidence"]),
            probabilities={str(k): float(v) for k, v in payload["probabilities"].items()},
            views=tuple({str(k): float(v) for k, v in view.items()} for view in payload["views"]),
        )
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise PayloadError(f"a decision: {exc}") from exc


def encode_frames(images: Sequence[Image]) -> list[str]:
    return [encode_image(np.asarray(image, dtype=np.uint8)) for image in images]
