"""The cameras' latest health and frame, as the ingest process last reported them.

Camera health is not history: a supervisor wants to know whether c2 is live *now* and what it
sees, not what it saw last Tuesday, so it is kept in memory, newest only, and never written to
the event log. A report older than ``STALE_AFTER_S`` is shown as ``unknown``: the ingest process
that should be sending them has stopped or lost its way to the API, and its last word is no
longer the camera's state.

The board holds no camera URLs: workers send the source already redacted, and the board does
not keep it at all (``GET /api/site`` is where an admin finds the configured source).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Literal, TypeAlias

CameraStateName: TypeAlias = Literal["connecting", "live", "stale", "down"]
"""``workers.sources.CameraState``'s values: what a worker may report (a test keeps them equal;
the backend does not import the workers)."""
STALE_AFTER_S = 15.0
"""Ingest reports every few seconds; three missed reports and then some means it is gone."""


@dataclass(frozen=True, slots=True)
class CameraReport:
    """What the ingest process says about one camera."""

    camera: str
    state: CameraStateName
    fps: float
    """Frames a second over the latest frames (0 unless live)."""
    frames_received: int
    last_frame_time: datetime | None
    reconnects: int
    last_error: str | None
    """Already free of credentials (the worker redacts; the API redacts once more)."""


@dataclass(frozen=True, slots=True)
class CameraFrame:
    time: datetime
    """The frame's own timestamp (the shop's clock)."""
    jpeg: bytes
    """The frame with the pose model's detections drawn on it."""


@dataclass(frozen=True, slots=True)
class CameraStatus:
    """One camera as the API shows it: the last report, judged by its age."""

    camera: str
    state: CameraStateName | Literal["unknown"]
    """``unknown``: never reported, or the last report is older than ``STALE_AFTER_S``."""
    report: CameraReport | None
    reported_at: datetime | None
    frame_time: datetime | None


class UnknownCamera(KeyError):
    """A report or frame for a camera the site does not have."""


class CameraBoard:
    """Thread-safe: ingest requests write, readers and the metrics scrape read."""

    def __init__(self, camera_ids: Sequence[str], clock: Callable[[], datetime]) -> None:
        self._ids = tuple(camera_ids)
        self._clock = clock
        self._lock = threading.Lock()
        self._reports: dict[str, tuple[CameraReport, datetime]] = {}
        self._frames: dict[str, CameraFrame] = {}

    @property
    def camera_ids(self) -> tuple[str, ...]:
        return self._ids

    def report(self, reports: Sequence[CameraReport]) -> None:
        """Keep each report as its camera's latest (all or none: one unknown camera refuses)."""
        for item in reports:
            self._known(item.camera)
        now = self._clock()
        with self._lock:
            for item in reports:
                self._reports[item.camera] = (item, now)

    def show_frame(self, camera: str, frame: CameraFrame) -> None:
        """Keep ``frame`` unless the camera already shows a later one (reports may cross)."""
        self._known(camera)
        with self._lock:
            current = self._frames.get(camera)
            if current is None or frame.time >= current.time:
                self._frames[camera] = frame

    def frame(self, camera: str) -> CameraFrame | None:
        self._known(camera)
        with self._lock:
            return self._frames.get(camera)

    def statuses(self) -> list[CameraStatus]:
        """Every site camera, in the site's order."""
        now = self._clock()
        with self._lock:
            reports = dict(self._reports)
            frames = {camera: frame.time for camera, frame in self._frames.items()}
        out = []
        for camera in self._ids:
            got = reports.get(camera)
            if got is None:
                out.append(CameraStatus(camera, "unknown", None, None, frames.get(camera)))
                continue
            report, at = got
            fresh = now - at <= timedelta(seconds=STALE_AFTER_S)
            state = report.state if fresh else "unknown"
            out.append(CameraStatus(camera, state, report, at, frames.get(camera)))
        return out

    def fps(self) -> Mapping[str, float]:
        """Each camera's reported frame rate; 0 where its state is not fresh and live."""
        return {
            status.camera: status.report.fps
            if status.report is not None and status.state == "live"
            else 0.0
            for status in self.statuses()
        }

    def up(self) -> Mapping[str, float]:
        """1 for each camera freshly reported live, else 0 (Prometheus' ``up`` convention)."""
        return {status.camera: float(status.state == "live") for status in self.statuses()}

    def _known(self, camera: str) -> None:
        if camera not in self._ids:
            raise UnknownCamera(camera)
