"""The two heavy, stateless steps of perception as Celery task bodies (issue 5 item 5).

``pose_batch(frames)``: the frames of one instant (``workers.payloads`` PNGs) -> the pose
model's detections for each, as JSON. ``classify_views(clips)``: one proposal's view clips ->
the fused ``ActivityDecision``, as JSON. Both are pure functions of their arguments and of the
worker's models: running one twice (a redelivery after a worker was killed) gives the same
answer, and the facts the ingest process builds from it keep their deterministic ids
(``backend.domain.events.keyed_event_id``), so the store refuses a second copy anyway.

The models are loaded once per worker process (``WorkerModels``: lazily, on the first task of
that process, never in the parent before it forks: an ONNX Runtime session does not survive a
fork) and kept for the life of the process. ``workers.celery_app`` registers these bodies as
tasks named ``POSE_TASK`` and ``CLASSIFY_TASK``; ``workers.remote`` calls them by name.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from workers.activity import OnnxActivityClassifier
from workers.payloads import (
    PayloadError,
    decision_to_json,
    decode_clip,
    decode_image,
    detections_to_json,
)
from workers.pose import OnnxPoseEstimator

POSE_TASK = "forgetrace.pose_batch"
CLASSIFY_TASK = "forgetrace.classify_views"


@dataclass
class WorkerModels:
    """The models one worker process runs, loaded on first use (module docstring)."""

    pose_model: Path
    activity_model: Path
    threads: int = 1
    _pose: OnnxPoseEstimator | None = field(default=None, init=False, repr=False)
    _activity: OnnxActivityClassifier | None = field(default=None, init=False, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, init=False, repr=False)

    def pose(self) -> OnnxPoseEstimator:
        with self._lock:
            if self._pose is None:
                from workers.perception import pipeline_estimator

                self._pose = pipeline_estimator(self.pose_model, self.threads)
            return self._pose

    def activity(self) -> OnnxActivityClassifier:
        with self._lock:
            if self._activity is None:
                self._activity = OnnxActivityClassifier(self.activity_model, self.threads)
            return self._activity


def pose_batch(models: WorkerModels, frames: Sequence[str]) -> list[dict[str, Any]]:
    """PNG frames -> each frame's detections as JSON (``workers.payloads``)."""
    if not isinstance(frames, list | tuple):
        raise PayloadError(f"pose takes a list of frames, not {type(frames).__name__}")
    images = [decode_image(frame) for frame in frames]
    return [detections_to_json(d) for d in models.pose().detect_batch(images)]


def classify_views(models: WorkerModels, clips: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """View clips of one proposal -> its fused decision as JSON."""
    if not isinstance(clips, list | tuple) or not clips:
        raise PayloadError("classification takes a non-empty list of view clips")
    views = [decode_clip(clip) for clip in clips]
    return decision_to_json(models.activity().classify(views))
