"""The front half of perception for one site: each time step's frames in, crane telemetry out.

Paper section 3.2.1 as one object: ``FrontEnd.step(time, frames)`` runs the pose model on the
cameras' frames of that instant (one batch), feeds each camera's ``SortTracker`` and hands the
tracks to the ``CraneLocalizer``, which returns one ``CranePosition`` per crane it can place.
A camera with no frame at that instant (dropped, late) is left out of ``frames``; its tracker
does not advance, so a short outage does not age its tracks. ``FrontEnd`` keeps the seconds
each stage took (``StageSeconds``), which is what ``bench/perception.py`` and
``forgetrace sim localize`` report as throughput.

Stateful and cheap except for the pose model: in production the pose call is what the Celery
workers take over (issue 5); here it runs in process.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from backend.domain.events import CranePosition
from backend.domain.site import Site
from workers.detections import Detections
from workers.localization import CraneLocalizer, FloorModel, StepAssignment
from workers.pose import OnnxPoseEstimator, PoseEstimator, PoseEstimatorConfig
from workers.tracking import SortTracker, Track


@dataclass
class StageSeconds:
    """Wall seconds spent per stage, summed over steps."""

    pose: float = 0.0
    tracking: float = 0.0
    localization: float = 0.0
    steps: int = 0
    frames: int = 0

    @property
    def total(self) -> float:
        return self.pose + self.tracking + self.localization


@dataclass(frozen=True)
class PerceptionStep:
    time: datetime
    detections: dict[str, Detections]
    tracks: dict[str, list[Track]]
    positions: list[CranePosition]
    assignment: StepAssignment | None = None
    """Which camera tracks the localizer gave each crane this step (``workers.pipeline`` cuts
    the crane's crops from their boxes)."""


TRACKING_CONF = 0.5
"""The pipeline decodes only detections scored at least this. On the held-out twin days of
``models/pose.md`` the shipped model's crane precision is 0.53 (recall 0.84) at 0.25 and 0.88
(recall 0.77) at 0.5 (``forgetrace train pose-eval ... --conf 0.5``): most detections between
the two are guesses at structure, such as the bridge edge of a crane that fills a view, and a
guess that persists becomes a confirmed track that misleads the association."""


def pipeline_estimator(model: Path, threads: int = 1) -> OnnxPoseEstimator:
    """The pose model as the pipeline runs it (``TRACKING_CONF``; ONNX Runtime ``threads``)."""
    config = PoseEstimatorConfig(path=model, conf_threshold=TRACKING_CONF, intra_op_threads=threads)
    return OnnxPoseEstimator(config)


@dataclass
class FrontEnd:
    site: Site
    estimator: PoseEstimator
    model: FloorModel | None = None
    """The floor model; None: the site's (``Site.floor_model_name``)."""
    seconds: StageSeconds = field(default_factory=StageSeconds)

    def __post_init__(self) -> None:
        self.localizer = CraneLocalizer(self.site, self.model)
        self.trackers = {camera.id: SortTracker() for camera in self.site.cameras}

    def step(self, time_: datetime, frames: Mapping[str, NDArray[np.uint8]]) -> PerceptionStep:
        """One synchronised instant: (H, W, 3) uint8 RGB frames by camera id."""
        unknown = sorted(set(frames) - set(self.trackers))
        if unknown:
            raise ValueError(f"frames from camera(s) not in the site: {', '.join(unknown)}")
        ids = list(frames)
        began = time.perf_counter()
        found = self.estimator.detect_batch([frames[c] for c in ids]) if ids else []
        detections = dict(zip(ids, found, strict=True))
        tracked = time.perf_counter()
        tracks = {c: self.trackers[c].update(detections[c]) for c in ids}
        located = time.perf_counter()
        positions = self.localizer.step(time_, tracks)
        done = time.perf_counter()
        self.seconds.pose += tracked - began
        self.seconds.tracking += located - tracked
        self.seconds.localization += done - located
        self.seconds.steps += 1
        self.seconds.frames += len(ids)
        assignment = self.localizer.last_assignment
        return PerceptionStep(time_, detections, tracks, positions, assignment)
