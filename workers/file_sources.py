"""Video sources pulled from files: a video file or a folder of images (issue 5).

- ``VideoFileSource``: a video file read with OpenCV's FFmpeg backend; frame i is at
  ``start + i / fps``, or at the times of a recorder's frame log (``read_frame_log``: the twin's
  ``<video stem>.frames.jsonl``, whose ``dropped`` frames are no frame at all).
- ``ImageFolderSource``: a folder of images in sorted name order, frame i at ``start + i / fps``.

Both are pulled, never read ahead of the time asked, so a replay runs as fast as the machine
allows, or at real pace (``frames(realtime=True)``, or ``ReplayClock(realtime=True)`` in
``workers.synchroniser``). A file that ended is ``down`` in its ``health()``. OpenCV's failures
become ``SourceNotFoundError``, ``EmptySourceError`` or ``UnreadableSourceError``
(``workers.sources``).
"""

from __future__ import annotations

import bisect
import json
import math
import time
from abc import abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path

import cv2
import numpy as np

from backend.domain.timestamps import parse_time
from workers.sources import (
    CameraHealth,
    CameraState,
    EmptySourceError,
    Frame,
    FrameSource,
    Image,
    SourceError,
    SourceNotFoundError,
    UnreadableSourceError,
)

IMAGE_SUFFIXES = frozenset({".bmp", ".jpeg", ".jpg", ".png", ".tif", ".tiff", ".webp"})


@dataclass(frozen=True)
class FrameLog:
    """A recorder's times for a video's frames; ``dropped`` frames hold no image of the scene."""

    times: tuple[datetime, ...]
    dropped: frozenset[int] = frozenset()

    def __post_init__(self) -> None:
        if any(b < a for a, b in zip(self.times, self.times[1:], strict=False)):
            raise ValueError("frame times must not decrease")


def frame_log_path(video: Path) -> Path:
    """Where the twin keeps a video's frame log: ``<video stem>.frames.jsonl`` beside it."""
    return video.with_name(video.stem + ".frames.jsonl")


def read_frame_log(path: Path) -> FrameLog:
    """A frame log file: one JSON object a line, ``{"frame": i, "time": ISO, "status": ...}``."""
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError as exc:
        raise SourceNotFoundError(f"{path}: no such frame log") from exc
    except OSError as exc:
        raise UnreadableSourceError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    times: list[datetime] = []
    dropped: set[int] = set()
    for number, line in enumerate((s for s in lines if s.strip()), 1):
        try:
            record = json.loads(line)
            if record["frame"] != len(times):
                raise ValueError(f"frame {record['frame']} where {len(times)} was expected")
            times.append(parse_time(record["time"]))
            if record.get("status") == "dropped":
                dropped.add(len(times) - 1)
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            raise UnreadableSourceError(f"{path}:{number}: bad frame record ({exc})") from exc
    try:
        return FrameLog(tuple(times), frozenset(dropped))
    except ValueError as exc:
        raise UnreadableSourceError(f"{path}: {exc}") from exc


class _Timeline:
    """Frame index <-> time: evenly spaced from a start, or a log's times."""

    def __init__(self, start: datetime, fps: float, log_: FrameLog | None) -> None:
        self.start, self.fps, self.log = start, fps, log_

    def time(self, index: int) -> datetime:
        if self.log is not None:
            return self.log.times[index]
        return self.start + timedelta(seconds=index / self.fps)

    def last_at(self, at: datetime) -> int:
        """The last frame index whose time is at or before ``at`` (-1: none)."""
        if self.log is not None:
            return bisect.bisect_right(self.log.times, at) - 1
        return math.floor((at - self.start).total_seconds() * self.fps + 1e-9)

    def dropped(self, index: int) -> bool:
        return self.log is not None and index in self.log.dropped


class FileSource(FrameSource):
    """Frames pulled from a file or folder, one reader at a time, never ahead of the time asked."""

    def __init__(self, camera_id: str, name: str, timeline: _Timeline) -> None:
        self.camera_id, self.name, self.timeline = camera_id, name, timeline
        self._next = 0
        self._latest: Frame | None = None
        self._ended = False
        self._error: str | None = None

    @abstractmethod
    def _skip(self) -> bool:
        """Move past the next frame without decoding it; False: there is none."""

    @abstractmethod
    def _decode(self) -> Image:
        """The frame last moved past, decoded (BGR)."""

    @abstractmethod
    def _count(self) -> int | None:
        """How many frames there are, where known for certain before reading them all."""

    def _count_hint(self) -> int | None:
        """How many frames there probably are (a container's header may say)."""
        return self._count()

    @property
    def first_time(self) -> datetime:
        return self.timeline.time(0)

    @property
    def finished(self) -> bool:
        return self._ended

    def latest(self, at: datetime) -> Frame | None:
        # Frames passed over are only grabbed; the newest one due is decoded. Where the frame
        # count is not known the last frame cannot be told in advance (and OpenCV cannot decode
        # a frame once the next grab failed), so each frame past the known count is decoded.
        last = self.timeline.last_at(at)
        count, known = self._count(), self._count_hint()
        if count is not None:
            last = min(last, count - 1)
        due = last if known is None else min(last, known - 1)
        wanted = next(
            (i for i in range(due, self._next - 1, -1) if not self.timeline.dropped(i)), -1
        )
        while not self._ended and self._next <= last:
            if not self._step():
                break
            index = self._next - 1
            beyond = known is None or index >= known - 1
            if index == wanted or (beyond and not self.timeline.dropped(index)):
                self._keep()
        if count is not None and self._next >= count:
            self._ended = True
        return self._latest

    def frames(self, realtime: bool = False) -> Iterator[Frame]:
        """Every frame left, in order (dropped ones skipped); ``realtime``: at the file's pace."""
        began, first = time.monotonic(), None
        count = self._count()
        while not self._ended and (count is None or self._next < count):
            if realtime:
                first = first or self.timeline.time(self._next)
                due_s = (self.timeline.time(self._next) - first).total_seconds()
                time.sleep(max(0.0, due_s - (time.monotonic() - began)))
            if self._step() and not self.timeline.dropped(self._next - 1):
                yield self._keep()
        self._ended = True

    def _step(self) -> bool:
        """Move past the next frame; False (and ended) at the end of the file."""
        if not self._skip():
            self._ended = True
            self._error = f"{self.name}: ended after {self._next} frames"
            return False
        self._next += 1
        return True

    def _keep(self) -> Frame:
        """Decode the frame last moved past as the newest frame."""
        index = self._next - 1
        if self._latest is not None and self._latest.index == index:
            return self._latest
        rgb = np.ascontiguousarray(cv2.cvtColor(self._decode(), cv2.COLOR_BGR2RGB), dtype=np.uint8)
        self._latest = Frame(self.camera_id, index, self.timeline.time(index), rgb)
        return self._latest

    def health(self) -> CameraHealth:
        latest = self._latest
        return CameraHealth(
            camera_id=self.camera_id,
            source=self.name,
            state=CameraState.DOWN if self._ended else CameraState.LIVE,
            frames_received=self._next,
            fps=0.0 if self._ended else self.timeline.fps,
            last_frame_time=None if latest is None else latest.time,
            reconnects=0,
            last_error=self._error,
            backoff_s=0.0,
        )


class VideoFileSource(FileSource):
    """A video file read with OpenCV's FFmpeg backend; times from ``start`` + i / fps or a log."""

    def __init__(
        self,
        camera_id: str,
        path: Path,
        *,
        start: datetime | None = None,
        fps: float | None = None,
        frame_log: FrameLog | None = None,
    ) -> None:
        path = Path(path)
        if not path.is_file():
            what = "is a folder, not a video file" if path.is_dir() else "no such video file"
            raise SourceNotFoundError(f"camera {camera_id}: {path}: {what}")
        if frame_log is None and start is None:
            raise ValueError(f"camera {camera_id}: {path}: give a start time or a frame log")
        if frame_log is not None and not frame_log.times:
            raise UnreadableSourceError(f"camera {camera_id}: {path}: its frame log is empty")
        capture = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
        if not capture.isOpened():
            raise UnreadableSourceError(f"camera {camera_id}: {path}: OpenCV cannot open the video")
        rate = fps if fps is not None else float(capture.get(cv2.CAP_PROP_FPS))
        if frame_log is None and not (rate > 0 and math.isfinite(rate)):
            capture.release()
            raise UnreadableSourceError(
                f"camera {camera_id}: {path}: the video has no frame rate; give fps"
            )
        first = frame_log.times[0] if frame_log is not None else start
        assert first is not None
        super().__init__(camera_id, str(path), _Timeline(first, rate, frame_log))
        self._capture = capture

    @classmethod
    def from_twin(cls, camera_id: str, path: Path) -> VideoFileSource:
        """A twin (or recorder) video timed by the frame log beside it."""
        try:
            frame_log = read_frame_log(frame_log_path(Path(path)))
        except SourceError as exc:
            raise type(exc)(f"camera {camera_id}: {exc}") from exc
        return cls(camera_id, path, frame_log=frame_log)

    def _count(self) -> int | None:
        return None if self.timeline.log is None else len(self.timeline.log.times)

    def _count_hint(self) -> int | None:
        counted = self._count()
        header = int(self._capture.get(cv2.CAP_PROP_FRAME_COUNT))
        return counted if counted is not None else header if header > 0 else None

    def _skip(self) -> bool:
        if self._capture.grab():
            return True
        if self._next == 0:
            raise UnreadableSourceError(
                f"camera {self.camera_id}: {self.name}: OpenCV decodes no frame of the video"
            )
        return False

    def _decode(self) -> Image:
        ok, image = self._capture.retrieve()
        if not ok:
            raise UnreadableSourceError(
                f"camera {self.camera_id}: {self.name}: frame {self._next - 1} cannot be decoded"
            )
        return np.asarray(image, dtype=np.uint8)

    def close(self) -> None:
        self._capture.release()


class ImageFolderSource(FileSource):
    """A folder of images: frame i is the i-th image in sorted name order, at start + i / fps."""

    def __init__(self, camera_id: str, folder: Path, *, start: datetime, fps: float) -> None:
        folder = Path(folder)
        if not folder.is_dir():
            what = "is a file, not a folder" if folder.exists() else "no such folder"
            raise SourceNotFoundError(f"camera {camera_id}: {folder}: {what}")
        if not fps > 0:
            raise ValueError(f"camera {camera_id}: fps must be positive, got {fps}")
        self.files = sorted(
            p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()
        )
        if not self.files:
            kinds = ", ".join(sorted(IMAGE_SUFFIXES))
            raise EmptySourceError(f"camera {camera_id}: {folder}: no image files ({kinds})")
        super().__init__(camera_id, str(folder), _Timeline(start, fps, None))

    def _count(self) -> int | None:
        return len(self.files)

    def _skip(self) -> bool:
        return self._next < len(self.files)

    def _decode(self) -> Image:
        path = self.files[self._next - 1]
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise UnreadableSourceError(f"camera {self.camera_id}: {path}: not a readable image")
        return np.asarray(image, dtype=np.uint8)

    def close(self) -> None:
        """Nothing to release: each image is opened and closed as it is read."""
