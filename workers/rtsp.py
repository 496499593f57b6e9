"""A camera's live RTSP stream as a frame source (issue 5).

``RtspSource`` reads the stream through OpenCV's FFmpeg backend over TCP, with open and read
timeouts (NOTES.md, "Video and RTSP"). A thread grabs continuously and keeps only the newest
frame, because a reader that takes one frame a second from a faster stream would otherwise read
ever older buffered frames (opencv#13145). A drop or a failed open is retried with capped
exponential back-off (``RtspSettings``), forever: a camera that comes back is picked up again
(DESIGN.md, principle 7). A live frame is timed by the wall clock when grabbed (frigate's
``-use_wallclock_as_timestamps``). ``health()`` says how the camera is doing: connecting, live,
stale or down, with frames, measured fps, reconnects, the last error and the back-off.

``check_rtsp_url`` refuses anything but an rtsp(s):// URL with a host up front
(``UnsupportedSourceError``); ``open_rtsp`` tells a refused or silent server from one that sends
no stream (``StreamOpenError``). Every URL in an error, log line or health report is redacted
(``redact_url``).
"""

from __future__ import annotations

import logging
import math
import os
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Self
from urllib.parse import urlsplit

import cv2
import numpy as np

from workers.sources import (
    CameraHealth,
    CameraState,
    Frame,
    FrameSource,
    Image,
    StreamOpenError,
    UnsupportedSourceError,
    redact_url,
)

log = logging.getLogger(__name__)

RTSP_SCHEMES = {"rtsp": 554, "rtsps": 322}
FFMPEG_OPTIONS_VARIABLE = "OPENCV_FFMPEG_CAPTURE_OPTIONS"
FFMPEG_OPTIONS = "rtsp_transport;tcp|analyzeduration;0|probesize;32"
"""TCP, not UDP: a lost UDP packet is a smeared frame; over TCP a frame is whole or late. No
stream probing beyond the first packet: the SDP already names the codec and its parameters, and
FFmpeg's default probe (5 s of stream) costs 5 s or more of wall time at 1 FPS, inside a lock
that OpenCV holds across every open of the process, so a site's cameras would (re)open one after
another, over 5 s each (three 1 FPS cameras: about 20 s after every drop of the server)."""


@dataclass(frozen=True)
class RtspSettings:
    """Timeouts and back-off of a stream; the defaults suit a CCTV camera on a plant network."""

    open_timeout_s: float = 10.0
    read_timeout_s: float = 5.0
    """A stream silent this long counts as dropped and is reopened."""
    backoff_initial_s: float = 1.0
    backoff_max_s: float = 30.0
    stale_after_s: float = 2.0
    """Open but frameless this long: ``stale`` in ``health()``."""
    retrieve_every_s: float = 0.1
    """Convert a grabbed frame to an image at most this often: decoding must see every frame,
    the colour conversion need not (the pipeline samples 1 a second)."""

    def backoff_s(self, failures: int) -> float:
        """The wait after ``failures`` failures in a row: doubling from the initial, capped."""
        return min(self.backoff_max_s, self.backoff_initial_s * 2.0 ** max(0, failures - 1))


def check_rtsp_url(url: str) -> tuple[str, int]:
    """(host, port) of an rtsp:// or rtsps:// URL; UnsupportedSourceError for anything else."""
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError as exc:
        raise UnsupportedSourceError(f"{redact_url(url)}: not a valid URL ({exc})") from exc
    if parts.scheme.lower() not in RTSP_SCHEMES:
        raise UnsupportedSourceError(
            f"{redact_url(url)}: unsupported scheme {parts.scheme or '(none)'!r}, "
            "expected rtsp:// or rtsps://"
        )
    if not parts.hostname:
        raise UnsupportedSourceError(f"{redact_url(url)}: no host in the URL")
    return parts.hostname, port or RTSP_SCHEMES[parts.scheme.lower()]


def open_rtsp(url: str, settings: RtspSettings) -> cv2.VideoCapture:
    """The stream opened over TCP within ``settings.open_timeout_s``, or StreamOpenError.

    A plain TCP connect comes first, so that "refused" or "unreachable" can be told apart from
    a server that answers without a stream (OpenCV only says that the open failed).
    """
    host, port = check_rtsp_url(url)
    shown = redact_url(url)
    began = time.monotonic()
    try:
        socket.create_connection((host, port), timeout=settings.open_timeout_s).close()
    except OSError as exc:
        reason = "no answer" if isinstance(exc, TimeoutError) else exc.strerror or str(exc)
        raise StreamOpenError(f"{shown}: cannot connect to {host}:{port}: {reason}") from exc
    left_ms = max(1, round((settings.open_timeout_s - (time.monotonic() - began)) * 1000))
    _use_tcp()
    params = [
        cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, left_ms,
        cv2.CAP_PROP_READ_TIMEOUT_MSEC, round(settings.read_timeout_s * 1000),
    ]  # fmt: skip
    capture = cv2.VideoCapture(url, cv2.CAP_FFMPEG, params)
    if capture.isOpened():
        return capture
    capture.release()
    took = time.monotonic() - began  # OpenCV waits the open timeout, then the read timeout
    if took >= settings.open_timeout_s * 0.9:
        why = f"the server sent no stream within the {settings.open_timeout_s:g} s open timeout"
    elif took >= settings.read_timeout_s * 0.9:
        why = f"the server sent no video within the {settings.read_timeout_s:g} s read timeout"
    else:
        why = "the server refused the stream (wrong path or credentials? not a video?)"
    raise StreamOpenError(f"{shown}: {why}")


_ENVIRONMENT_LOCK = threading.Lock()


def _use_tcp() -> None:
    """Set OpenCV's FFmpeg options (read at each open) once: writing the environment while
    another camera's thread reads it in C is not safe, so later opens find it set and leave it."""
    with _ENVIRONMENT_LOCK:
        if os.environ.get(FFMPEG_OPTIONS_VARIABLE) != FFMPEG_OPTIONS:
            os.environ[FFMPEG_OPTIONS_VARIABLE] = FFMPEG_OPTIONS


class RtspSource(FrameSource):
    """A camera's RTSP stream, grabbed continuously in a thread that reconnects with back-off.

    ``start()`` (or ``with``) starts the thread; ``close()`` stops it, within the open or read
    timeout at worst (OpenCV cannot interrupt a blocked read sooner).
    """

    def __init__(self, camera_id: str, url: str, settings: RtspSettings | None = None) -> None:
        try:
            check_rtsp_url(url)
        except UnsupportedSourceError as exc:
            raise UnsupportedSourceError(f"camera {camera_id}: {exc}") from exc
        self.camera_id, self.settings = camera_id, settings or RtspSettings()
        self._url = url
        self.shown_url = redact_url(url)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"rtsp-{camera_id}", daemon=True)
        self._status = _StreamStatus()
        self._frame: Frame | None = None  # the newest image as RGB, converted when first asked

    def start(self) -> Self:
        self._thread.start()
        return self

    def __enter__(self) -> Self:
        return self.start()

    @property
    def finished(self) -> bool:
        return self._stop.is_set()

    def latest(self, at: datetime) -> Frame | None:
        with self._lock:
            grabbed = self._status.image
        if grabbed is None:
            return None
        index, when, image = grabbed
        if self._frame is None or self._frame.index != index:
            rgb = np.ascontiguousarray(cv2.cvtColor(image, cv2.COLOR_BGR2RGB), dtype=np.uint8)
            self._frame = Frame(self.camera_id, index, when, rgb)
        return self._frame

    def health(self) -> CameraHealth:
        now = time.monotonic()
        with self._lock:
            s = self._status
            state = s.state
            if state is CameraState.LIVE and now - s.last_grab_mono > self.settings.stale_after_s:
                state = CameraState.STALE
            recent = [t for t in s.grabs if now - t <= 2.0]
            span = recent[-1] - recent[0] if len(recent) >= 2 else 0.0
            fps = (len(recent) - 1) / span if span > 0 else 0.0
            return CameraHealth(
                camera_id=self.camera_id,
                source=self.shown_url,
                state=state,
                frames_received=s.frames,
                fps=fps if state is CameraState.LIVE else 0.0,
                last_frame_time=s.last_frame_time,
                reconnects=max(0, s.opens - 1),
                last_error=s.error,
                backoff_s=s.backoff_s if state is CameraState.DOWN else 0.0,
            )

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            limit = max(self.settings.open_timeout_s, self.settings.read_timeout_s) + 1.0
            self._thread.join(limit)

    def _run(self) -> None:
        failures = 0
        while not self._stop.is_set():
            self._set(state=CameraState.CONNECTING)
            with self._lock:
                self._status.opens += 1
            try:
                error, got_frames = self._connect_and_pump()
            except StreamOpenError as exc:
                error, got_frames = str(exc), False
            except Exception as exc:  # the thread must never die silently: report, retry
                error, got_frames = f"{self.shown_url}: {type(exc).__name__}: {exc}", False
            if got_frames:
                failures = 0
            if self._stop.is_set():
                break
            failures += 1
            wait = self.settings.backoff_s(failures)
            log.warning("camera %s: %s; retrying in %.1f s", self.camera_id, error, wait)
            self._set(state=CameraState.DOWN, error=error, backoff_s=wait)
            self._stop.wait(wait)
        self._set(state=CameraState.DOWN)

    def _connect_and_pump(self) -> tuple[str, bool]:
        capture = open_rtsp(self._url, self.settings)
        log.info("camera %s: %s open", self.camera_id, self.shown_url)
        try:
            return self._pump(capture)
        finally:
            capture.release()

    def _pump(self, capture: cv2.VideoCapture) -> tuple[str, bool]:
        """Grab until the stream fails or the source closes: (why it stopped, any frame?)."""
        got, last_retrieve = False, -math.inf
        while not self._stop.is_set():
            asked = time.monotonic()
            grabbed = capture.grab()
            waited_s = time.monotonic() - asked
            # A grab that outlived the read timeout was interrupted; OpenCV may still hand out
            # a leftover frame or two, each after another full timeout: count it as the drop.
            if waited_s >= self.settings.read_timeout_s * 0.9:
                return f"{self.shown_url}: no frame for {waited_s:.1f} s (read timeout)", got
            if not grabbed:
                return f"{self.shown_url}: the stream ended (closed by the server?)", got
            now, when = time.monotonic(), datetime.now(UTC)
            image = None
            if now - last_retrieve >= self.settings.retrieve_every_s:
                ok, decoded = capture.retrieve()
                if ok:
                    image, last_retrieve = np.asarray(decoded, dtype=np.uint8), now
            with self._lock:
                s = self._status
                s.state = CameraState.LIVE
                s.frames += 1
                s.grabs.append(now)
                s.last_grab_mono, s.last_frame_time = now, when
                if image is not None:
                    s.image = (s.frames - 1, when, image)
            got = True
        return "closed", got

    def _set(self, state: CameraState, error: str | None = None, backoff_s: float = 0.0) -> None:
        with self._lock:
            self._status.state = state
            self._status.backoff_s = backoff_s
            if error is not None:
                self._status.error = redact_url(error)


@dataclass
class _StreamStatus:
    """What the grabbing thread shares with readers (under ``RtspSource._lock``)."""

    state: CameraState = CameraState.CONNECTING
    frames: int = 0
    opens: int = 0
    grabs: deque[float] = field(default_factory=lambda: deque(maxlen=64))
    last_grab_mono: float = -math.inf
    last_frame_time: datetime | None = None
    error: str | None = None
    backoff_s: float = 0.0
    image: tuple[int, datetime, Image] | None = None
    """(frame number, time, BGR) of the newest retrieved frame."""
