"""The keyframes of a recognised primitive: what an operator looks at instead of the bay.

For each camera whose clip the classifier saw, two JPEGs: ``crop``, the crane's crop nearest
to t_act (the classifier's own input, at its resolution), and ``frame``, that camera's whole
frame at the step that decided the primitive (the crane has just moved on, so it shows what
was left where). ``evidence_json`` is the ingest API's form (``backend.api.evidence``).

Pure: images in, bytes out; the pipeline calls it once per emitted fact, which at a few facts
a minute costs nothing next to pose.
"""

from __future__ import annotations

import base64
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from backend.domain.timestamps import format_time

CROP_QUALITY = 90
FRAME_QUALITY = 80


@dataclass(frozen=True)
class EvidenceImage:
    camera: str
    kind: Literal["crop", "frame"]
    time: datetime
    """The instant the image shows."""
    jpeg: bytes


def jpeg(image: NDArray[np.uint8], quality: int) -> bytes:
    """An RGB image as JPEG bytes."""
    ok, data = cv2.imencode(
        ".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]
    )
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 image
        raise RuntimeError("an image could not be encoded as JPEG")
    return bytes(data.tobytes())


def keyframes(
    crops: Mapping[str, Sequence[tuple[datetime, NDArray[np.uint8]]]],
    frames: Mapping[str, NDArray[np.uint8]],
    frame_time: datetime,
    t_act: datetime,
) -> tuple[EvidenceImage, ...]:
    """Per camera of ``crops`` (time, RGB crop), its crop nearest ``t_act`` and, if ``frames``
    holds one, its whole frame (taken at ``frame_time``); by camera, crop first."""
    found: list[EvidenceImage] = []
    for camera in sorted(crops):
        if not crops[camera]:
            continue
        taken, image = min(crops[camera], key=lambda crop: abs((crop[0] - t_act).total_seconds()))
        found.append(EvidenceImage(camera, "crop", taken, jpeg(image, CROP_QUALITY)))
        if camera in frames:
            found.append(
                EvidenceImage(camera, "frame", frame_time, jpeg(frames[camera], FRAME_QUALITY))
            )
    return tuple(found)


def evidence_json(event_id: str, image: EvidenceImage) -> dict[str, str]:
    """One keyframe as ``POST /api/ingest/evidence`` takes it."""
    return {
        "event_id": event_id,
        "camera": image.camera,
        "kind": image.kind,
        "time": format_time(image.time),
        "jpeg": base64.b64encode(image.jpeg).decode("ascii"),
    }
