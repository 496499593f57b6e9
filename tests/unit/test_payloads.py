"""What the Celery tasks carry (workers/payloads.py): lossless images, exact detections.

The distributed mode must compute what the embedded mode computes, so every round trip here is
exact: pixels, float boxes and keypoints, probabilities; and a malformed payload is refused
naming the part.
"""

from __future__ import annotations

import numpy as np
import pytest

from workers.activity import ActivityDecision
from workers.detections import Detections
from workers.payloads import (
    PayloadError,
    decision_from_json,
    decision_to_json,
    decode_clip,
    decode_image,
    detections_from_json,
    detections_to_json,
    encode_clip,
    encode_image,
)

RNG = np.random.default_rng(7)


def test_an_image_comes_back_pixel_for_pixel() -> None:
    image = RNG.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    assert np.array_equal(decode_image(encode_image(image)), image)


def test_a_view_clip_comes_back_frame_for_frame() -> None:
    clip = RNG.integers(0, 256, (4, 16, 16, 3), dtype=np.uint8)
    back = decode_clip(encode_clip(clip))
    assert back.shape == clip.shape
    assert np.array_equal(back, clip)


@pytest.mark.parametrize("count", [0, 1, 3])
def test_detections_come_back_exactly(count: int) -> None:
    boxes = RNG.uniform(0, 640, (count, 4))
    boxes[:, [0, 2]] = np.sort(boxes[:, [0, 2]], axis=1)
    boxes[:, [1, 3]] = np.sort(boxes[:, [1, 3]], axis=1)
    keypoints = np.concatenate(
        [RNG.uniform(0, 640, (count, 3, 2)), RNG.uniform(0, 1, (count, 3, 1))], axis=2
    )
    detections = Detections(
        np.zeros(count, dtype=np.int64), boxes, RNG.uniform(0, 1, count), keypoints
    )
    back = detections_from_json(detections_to_json(detections))
    for name in ("class_ids", "boxes_xyxy", "scores", "keypoints"):
        assert np.array_equal(getattr(back, name), getattr(detections, name)), name
    assert back.keypoints.shape == (count, 3, 3)


def test_a_decision_comes_back_exactly() -> None:
    decision = ActivityDecision(
        "grasp",
        0.9094430208206177,
        {"grasp": 0.9094430208206177, "release": 0.05, "none": 0.0405569791793823},
        ({"grasp": 0.9, "release": 0.05, "none": 0.05},),
    )
    assert decision_from_json(decision_to_json(decision)) == decision


@pytest.mark.parametrize(
    ("decode", "payload", "message"),
    [
        (decode_image, 3, "base64 PNG string"),
        (decode_image, "not base64!", "not base64"),
        (decode_clip, {"frames": 3, "png": encode_image(np.zeros((4, 2, 3), np.uint8))}, "rows"),
        (detections_from_json, {"class_ids": [0]}, "detections"),
        (decision_from_json, {"activity": "grasp"}, "a decision"),
    ],
)
def test_a_malformed_payload_is_refused_naming_the_part(
    decode: object, payload: object, message: str
) -> None:
    assert callable(decode)
    with pytest.raises(PayloadError, match=message):
        decode(payload)
