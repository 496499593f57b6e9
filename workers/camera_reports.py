"""What the camera page shows: each camera's health and its latest frame, detections drawn.

``CameraReporter.offer`` is called once per pipeline step with the cameras' health, the step's
frames and what perception made of them. At most every ``health_every_s`` it hands on the
health, at most every ``frame_every_s`` one JPEG per camera with the tracked cranes and doors
drawn (``annotated_jpeg``). Where they go is the ``deliver`` callable: ``http_delivery`` posts
them to the backend's ``/api/ingest/cameras`` routes; the demo, which runs the API in the same
process, hands them to its ``CameraBoard`` directly.

Reports are worth only their newest value, so unlike facts and telemetry (``workers.emit``) they
are never spooled or resent: delivery runs on a thread of its own with a one-report mailbox,
and a report that finds the mailbox full replaces what waits there. A slow or absent backend
costs perception nothing but a JPEG encode every few seconds.
"""

from __future__ import annotations

import json
import logging
import threading
import time
import urllib.parse
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime

import cv2
import numpy as np
from numpy.typing import NDArray

from workers.detections import CRANE
from workers.emit import BackendUnreachable, Transport, urllib_transport
from workers.evidence import FRAME_QUALITY, jpeg
from workers.perception import PerceptionStep
from workers.sources import CameraHealth, redact_url

log = logging.getLogger(__name__)

CRANE_RGB = (255, 140, 0)
DOOR_RGB = (0, 200, 255)
KEYPOINT_RGB = (60, 230, 60)
KEYPOINT_MIN_CONF = 0.5


@dataclass(frozen=True)
class CameraUpdate:
    """What one delivery carries: health (may be empty) and frames (may be empty)."""

    health: tuple[CameraHealth, ...]
    frames: Mapping[str, tuple[datetime, bytes]]
    """JPEG and frame time by camera id."""


Delivery = Callable[[CameraUpdate], None]


def annotated_jpeg(
    image: NDArray[np.uint8], step: PerceptionStep, camera: str, quality: int = FRAME_QUALITY
) -> bytes:
    """``image`` (RGB) as a JPEG with ``camera``'s confirmed tracks of ``step`` drawn: boxes,
    keypoints, and the crane each crane track was taken for (``?`` when none)."""
    out = np.array(image, dtype=np.uint8)  # a copy: the frame itself is the pipeline's
    named: dict[int, str] = {}
    if step.assignment is not None:
        for crane, observations in step.assignment.observations.items():
            for observation in observations:
                if observation.camera_id == camera:
                    named[observation.track_id] = crane
    for track in step.tracks.get(camera, []):
        if not track.confirmed or track.frames_since_update > 0:
            continue
        is_crane = track.class_id == CRANE
        colour = CRANE_RGB if is_crane else DOOR_RGB
        x0, y0, x1, y1 = (round(float(v)) for v in track.box_xyxy)
        cv2.rectangle(out, (x0, y0), (x1, y1), colour, 2, cv2.LINE_AA)
        label = named.get(track.track_id, "?") if is_crane else "door"
        cv2.putText(
            out, f"{label} {track.score:.2f}", (x0, max(12, y0 - 4)), cv2.FONT_HERSHEY_SIMPLEX,
            0.45, colour, 1, cv2.LINE_AA,
        )  # fmt: skip
        for x, y, conf in track.keypoints:
            if conf >= KEYPOINT_MIN_CONF:
                cv2.circle(
                    out, (round(float(x)), round(float(y))), 3, KEYPOINT_RGB, -1, cv2.LINE_AA
                )
    return jpeg(out, quality)


def report_json(health: CameraHealth) -> dict[str, object]:
    """The ``/api/ingest/cameras`` form of one camera's health."""
    return {
        "camera": health.camera_id,
        "state": health.state.value,
        "fps": float(health.fps),
        "frames_received": health.frames_received,
        "last_frame_time": None
        if health.last_frame_time is None
        else health.last_frame_time.isoformat(),
        "reconnects": health.reconnects,
        "last_error": None if health.last_error is None else redact_url(health.last_error),
    }


def http_delivery(
    base_url: str, token: str, *, timeout_s: float = 5.0, transport: Transport = urllib_transport
) -> Delivery:
    """Posts each update to the backend; an answer other than 2xx, or none, is logged once
    per kind of trouble and otherwise dropped (the next report replaces it anyway)."""
    base = base_url.rstrip("/")
    auth = {"Authorization": f"Bearer {token}"}
    troubles: set[str] = set()

    def complain(what: str) -> None:
        if what not in troubles:
            troubles.add(what)
            log.warning("camera reports: %s (reported once; later reports are dropped too)", what)

    def post(url: str, body: bytes, media: str) -> None:
        try:
            answer = transport(url, body, {**auth, "Content-Type": media}, timeout_s)
        except BackendUnreachable as exc:
            complain(f"the backend is unreachable: {exc}")
            return
        if not 200 <= answer.status < 300:
            complain(f"{url.removeprefix(base)} answered {answer.status}: {answer.body[:200]!r}")

    def deliver(update: CameraUpdate) -> None:
        if update.health:
            body = json.dumps({"cameras": [report_json(h) for h in update.health]})
            post(f"{base}/api/ingest/cameras", body.encode(), "application/json")
        for camera, (taken, image) in update.frames.items():
            query = urllib.parse.urlencode({"time": taken.isoformat()})
            path = urllib.parse.quote(camera, safe="")
            post(f"{base}/api/ingest/cameras/{path}/frame?{query}", image, "image/jpeg")

    return deliver


@dataclass
class CameraReporter:
    """Hands on health and annotated frames at their own pace (module docstring)."""

    deliver: Delivery
    health_every_s: float = 2.0
    frame_every_s: float = 5.0
    clock: Callable[[], float] = time.monotonic
    _last_health: float = field(default=-float("inf"), init=False)
    _last_frames: float = field(default=-float("inf"), init=False)
    _mailbox: CameraUpdate | None = field(default=None, init=False)
    _wake: threading.Condition = field(default_factory=threading.Condition, init=False)
    _stopped: bool = field(default=False, init=False)
    _thread: threading.Thread | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        if self.health_every_s <= 0 or self.frame_every_s <= 0:
            raise ValueError("health_every_s and frame_every_s must be positive")

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="camera-reports", daemon=True)
        self._thread.start()

    def offer(
        self,
        health: Sequence[CameraHealth],
        frames: Mapping[str, NDArray[np.uint8]] | None = None,
        step: PerceptionStep | None = None,
        *,
        force: bool = False,
    ) -> None:
        """Called every step; builds an update only when one is due (or ``force``)."""
        now = self.clock()
        send_health = force or now - self._last_health >= self.health_every_s
        send_frames = (
            frames is not None
            and step is not None
            and now - self._last_frames >= self.frame_every_s
        )
        if not (send_health or send_frames):
            return
        jpegs: dict[str, tuple[datetime, bytes]] = {}
        if send_frames and frames is not None and step is not None:
            self._last_frames = now
            for camera, image in frames.items():
                jpegs[camera] = (step.time, annotated_jpeg(image, step, camera))
        if send_health:
            self._last_health = now
        update = CameraUpdate(tuple(health) if send_health else (), jpegs)
        if self._thread is None:  # not started: deliver in the caller's thread
            self._deliver(update)
            return
        with self._wake:
            self._mailbox = _merged(self._mailbox, update)
            self._wake.notify()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Deliver what waits, then end the thread."""
        with self._wake:
            self._stopped = True
            self._wake.notify()
        if self._thread is not None:
            self._thread.join(timeout_s)

    def _run(self) -> None:
        while True:
            with self._wake:
                while self._mailbox is None and not self._stopped:
                    self._wake.wait()
                update, self._mailbox = self._mailbox, None
                stopped = self._stopped
            if update is not None:
                self._deliver(update)
            if stopped:
                return

    def _deliver(self, update: CameraUpdate) -> None:
        try:
            self.deliver(update)
        except Exception:  # a report must never take perception down with it
            log.exception("camera reports: delivery failed")


def _merged(waiting: CameraUpdate | None, newer: CameraUpdate) -> CameraUpdate:
    """``newer``, keeping from ``waiting`` what ``newer`` does not replace."""
    if waiting is None:
        return newer
    return CameraUpdate(newer.health or waiting.health, {**waiting.frames, **newer.frames})
