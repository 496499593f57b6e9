"""The live pipeline's video sources: what every one shares, and the errors they raise (issue 5).

The first stage of DESIGN.md's data flow ("ingest: decode, timestamp, synchronise views"). Every
source hands out timestamped ``Frame`` objects of (H, W, 3) uint8 RGB, the form ``FrontEnd.step``
takes, through one question, ``FrameSource.latest(at)``: "the newest frame you have at or before
``at``"; ``health()`` says how each camera is doing (``CameraHealth``: connecting, live, stale or
down; frames, measured fps, reconnects, the last error, the back-off). The sources and what
joins them:

- ``workers.file_sources``: ``VideoFileSource`` and ``ImageFolderSource``, pulled from files.
- ``workers.rtsp``: ``RtspSource``, a camera's RTSP stream, grabbed in a thread.
- ``workers.site_sources``: ``source_for_camera``, the source a site camera's ``source`` names.
- ``workers.synchroniser``: ``Synchroniser``, the sources' fresh frames as one ``SyncedInstant``
  a period.

Credentials never leave the sources: ``redact_url`` replaces ``user:pass@`` in any URL with
``*:*@`` (as frigate does) in every error, log line and health report.

Errors (OpenCV's failures are translated into these where they happen, ``raise ... from``)::

    SourceError
    ├── SourceNotFoundError     the file or folder does not exist
    ├── EmptySourceError        an image folder with no image in it
    ├── UnreadableSourceError   OpenCV cannot open or decode the video or an image, or the video
    │                           has no frame rate and none was given
    ├── UnsupportedSourceError  a URL whose scheme is not rtsp(s) or a file (also a ValueError)
    └── StreamOpenError         an RTSP stream that could not be opened (refused, no answer
                                within the open timeout, or no video from the server)
"""

from __future__ import annotations

import re
from abc import ABC, abstractmethod
from collections.abc import Collection
from dataclasses import dataclass
from datetime import datetime
from enum import StrEnum
from types import TracebackType
from typing import Self

import numpy as np
from numpy.typing import NDArray

Image = NDArray[np.uint8]


class SourceError(RuntimeError):
    """A video source that cannot be used; the message names it (credentials redacted)."""


class SourceNotFoundError(SourceError):
    """The file or folder does not exist."""


class EmptySourceError(SourceError):
    """An image folder with no image in it."""


class UnreadableSourceError(SourceError):
    """OpenCV cannot open or decode it, or a video has no frame rate and none was given."""


class UnsupportedSourceError(SourceError, ValueError):
    """A URL that is neither rtsp(s):// nor a file."""


class StreamOpenError(SourceError):
    """An RTSP stream that could not be opened."""


_USERINFO = re.compile(r"(?P<scheme>\b[a-zA-Z][a-zA-Z0-9+.-]*://)[^\s/?#]*@")


def redact_url(text: str) -> str:
    """``text`` with the ``user:pass@`` of every URL in it replaced by ``*:*@``."""
    return _USERINFO.sub(r"\g<scheme>*:*@", text)


@dataclass(frozen=True, eq=False)
class Frame:
    """One camera's image at one instant: (H, W, 3) uint8 RGB."""

    camera_id: str
    index: int
    """The source's frame number (file: position in the file; stream: count since start)."""
    time: datetime
    image: Image

    def __post_init__(self) -> None:
        shape, dtype = self.image.shape, self.image.dtype
        if len(shape) != 3 or shape[2] != 3 or dtype != np.uint8:
            raise ValueError(
                f"camera {self.camera_id}: a {shape} {dtype} frame, not (H, W, 3) uint8"
            )


class CameraState(StrEnum):
    CONNECTING = "connecting"
    """Opening the stream (the first time or after a drop)."""
    LIVE = "live"
    """Frames arriving."""
    STALE = "stale"
    """Open, but no frame for longer than the staleness limit."""
    DOWN = "down"
    """Not open: the stream dropped or could not be opened (waiting to retry), or a file ended."""


@dataclass(frozen=True)
class CameraHealth:
    """How one camera's source is doing, safe to show anyone (no credentials)."""

    camera_id: str
    source: str
    """The URL (credentials redacted) or path."""
    state: CameraState
    frames_received: int
    fps: float
    """Frames a second, measured over the latest frames (0 unless live)."""
    last_frame_time: datetime | None
    reconnects: int
    """Opens tried after the first one."""
    last_error: str | None
    backoff_s: float
    """The wait before the next try while down (0 otherwise)."""


class FrameSource(ABC):
    """One camera's frames, asked for by time."""

    camera_id: str

    @abstractmethod
    def latest(self, at: datetime) -> Frame | None:
        """The newest frame at or before ``at`` (a stream: the newest it has); None: none yet."""

    @property
    @abstractmethod
    def finished(self) -> bool:
        """True when no frame will ever come again (a file that ended, a closed stream)."""

    @abstractmethod
    def health(self) -> CameraHealth: ...

    @abstractmethod
    def close(self) -> None:
        """Release what the source holds (idempotent)."""

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def camera_health(sources: Collection[FrameSource]) -> dict[str, CameraHealth]:
    """Every source's health by camera id (what a status endpoint shows)."""
    return {s.camera_id: s.health() for s in sources}
