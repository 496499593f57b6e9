"""A primitive's keyframes: per view, the crop nearest t_act and the deciding step's frame."""

from __future__ import annotations

import base64
from datetime import UTC, datetime, timedelta

import cv2
import numpy as np

from workers.evidence import evidence_json, keyframes

T0 = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)


def grey(level: int, size: int = 32) -> np.ndarray:
    return np.full((size, size, 3), level, np.uint8)


def level_of(jpeg: bytes) -> int:
    image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None
    return round(float(image.mean()))


def test_each_view_gives_its_crop_nearest_t_act_and_its_whole_frame() -> None:
    crops = {
        "c2": [(T0 + timedelta(seconds=s), grey(40 * s)) for s in range(5)],
        "c1": [(T0, grey(10))],
    }
    frames = {"c1": grey(200, 64), "c2": grey(220, 64)}

    found = keyframes(crops, frames, T0 + timedelta(seconds=9), T0 + timedelta(seconds=2.4))

    assert [(k.camera, k.kind) for k in found] == [
        ("c1", "crop"),
        ("c1", "frame"),
        ("c2", "crop"),
        ("c2", "frame"),
    ]
    c2_crop = found[2]
    assert c2_crop.time == T0 + timedelta(seconds=2)
    assert abs(level_of(c2_crop.jpeg) - 80) <= 2
    assert found[3].time == T0 + timedelta(seconds=9)
    assert abs(level_of(found[3].jpeg) - 220) <= 2


def test_a_view_without_a_frame_gives_only_its_crop() -> None:
    found = keyframes({"c3": [(T0, grey(50))]}, {}, T0, T0)

    assert [(k.camera, k.kind) for k in found] == [("c3", "crop")]


def test_the_ingest_form_carries_the_jpeg_in_base64() -> None:
    (crop,) = keyframes({"c3": [(T0, grey(50))]}, {}, T0, T0)

    sent = evidence_json("ev-1", crop)

    assert sent["event_id"] == "ev-1"
    assert sent["time"] == "2024-10-01T06:00:00.000Z"
    assert base64.b64decode(sent["jpeg"]) == crop.jpeg
