"""A generated run directory as its readers see it: cameras, per-frame ground truth, intervals.

The layout is ``forgetrace sim generate``'s (DESIGN.md, command line contracts):
``cameras/<cam>.mp4`` with ``<cam>.frames.jsonl`` (``sim.video``: frame, time, status ``ok`` |
``dropped`` | ``frozen``), ``truth/annotations/<cam>.jsonl`` (one ``sim.annotate.frame_record``
per frame) and ``truth/intervals.jsonl`` (``sim.truth``: the stationary intervals of eq. 4 with
their true labels). ``read_run`` checks that the timestamps and annotation files agree frame for
frame; ``CameraRecording.images`` decodes only the frames asked for, in one sequential OpenCV
pass, so a two-hour run never sits in memory. Every problem is a ``RecordingError`` naming the
file (and line).
"""

from __future__ import annotations

import bisect
import functools
import json
from collections.abc import Collection, Generator
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from backend.domain.timestamps import parse_time
from sim.annotate import Annotation
from sim.truth import StationaryInterval
from sim.video import timestamps_path

LABELS = ("grasp", "release", "none")


class RecordingError(RuntimeError):
    """A run directory that cannot be read; the message names the file."""


@dataclass(frozen=True)
class RecordedFrame:
    index: int
    time: datetime
    status: str
    annotations: tuple[Annotation, ...]

    def crane(self, crane_id: str) -> Annotation | None:
        return next(
            (a for a in self.annotations if a.kind == "crane" and a.object_id == crane_id), None
        )


@dataclass(frozen=True)
class CameraRecording:
    """One camera of a run: its video and, per frame, the status and the 2-D ground truth."""

    camera_id: str
    video: Path
    frames: tuple[RecordedFrame, ...]

    @functools.cached_property
    def times(self) -> list[datetime]:
        """Each frame's time, in frame order (increasing)."""
        return [f.time for f in self.frames]

    def frame_size(self) -> tuple[int, int]:
        """(width, height) of the video, from its header."""
        capture = cv2.VideoCapture(str(self.video))
        try:
            if not capture.isOpened():
                raise RecordingError(f"{self.video}: OpenCV cannot open the video")
            width = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH))
            height = int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
        finally:
            capture.release()
        if width <= 0 or height <= 0:
            raise RecordingError(f"{self.video}: OpenCV reports no frame size")
        return width, height

    def images(
        self, wanted: Collection[int]
    ) -> Generator[tuple[int, NDArray[np.uint8]], None, None]:
        """(frame index, BGR image) of the ``wanted`` frames, in order, in one decoding pass."""
        if not wanted:
            return
        last = max(wanted)
        capture = cv2.VideoCapture(str(self.video))
        if not capture.isOpened():
            raise RecordingError(f"{self.video}: OpenCV cannot open the video")
        try:
            for index in range(last + 1):
                ok, image = capture.read()
                if not ok:
                    raise RecordingError(
                        f"{self.video}: the video ends at frame {index}, its timestamps file "
                        f"names {len(self.frames)}"
                    )
                if index in wanted:
                    yield index, np.asarray(image, dtype=np.uint8)
        finally:
            capture.release()


@dataclass(frozen=True)
class RunRecording:
    name: str
    path: Path
    cameras: tuple[CameraRecording, ...]
    intervals: tuple[StationaryInterval, ...]

    def cameras_seeing(self, crane_id: str, instant: datetime) -> tuple[str, ...]:
        """The cameras whose frame nearest ``instant`` shows the crane, by the annotations: in
        the frame and not hidden behind other geometry (however little of it: a sliver at the
        frame's edge counts)."""
        seeing = []
        for camera in self.cameras:
            times = camera.times
            if not times:
                continue
            k = bisect.bisect_left(times, instant)
            nearest = min(
                (i for i in (k - 1, k) if 0 <= i < len(times)),
                key=lambda i: abs((times[i] - instant).total_seconds()),
            )
            annotation = camera.frames[nearest].crane(crane_id)
            if annotation is not None and not annotation.occluded:
                seeing.append(camera.camera_id)
        return tuple(seeing)


def _jsonl(path: Path) -> list[dict[str, Any]]:
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    records = []
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as exc:
            raise RecordingError(f"{path}:{number}: not JSON ({exc.msg})") from exc
        if not isinstance(record, dict):
            raise RecordingError(f"{path}:{number}: not a JSON object")
        records.append(record)
    return records


def _read_camera(run_dir: Path, video: Path) -> CameraRecording:
    camera_id = video.stem
    log = timestamps_path(video)
    notes = run_dir / "truth" / "annotations" / f"{camera_id}.jsonl"
    stamps, truths = _jsonl(log), _jsonl(notes)
    if len(stamps) != len(truths):
        raise RecordingError(f"{notes}: {len(truths)} frames, but {log} has {len(stamps)}")
    frames = []
    for k, (stamp, truth) in enumerate(zip(stamps, truths, strict=True)):
        try:
            if stamp["frame"] != k or truth["frame"] != k:
                raise RecordingError(f"{notes}: frame {k} is out of order")
            if stamp["status"] != truth["status"]:
                raise RecordingError(
                    f"{notes}: frame {k} is {truth['status']} but {log} says {stamp['status']}"
                )
            time = parse_time(stamp["time"])
            annotations = tuple(Annotation.from_json(a) for a in truth["annotations"])
        except (KeyError, TypeError, ValueError) as exc:
            raise RecordingError(f"{notes}: frame {k}: malformed record ({exc})") from exc
        frames.append(RecordedFrame(k, time, str(stamp["status"]), annotations))
    return CameraRecording(camera_id, video, tuple(frames))


def _read_interval(path: Path, record: dict[str, Any]) -> StationaryInterval:
    try:
        handling = record["handling_time"]
        label = record["label"]
        if label not in LABELS:
            raise ValueError(f"unknown label {label!r}")
        return StationaryInterval(
            crane=str(record["crane"]),
            start=parse_time(record["start"]),
            end=parse_time(record["end"]),
            label=label,
            handling_time=parse_time(handling) if handling else None,
            workpiece=record.get("workpiece"),
            cause=str(record.get("cause", label)),
            closed=bool(record["closed"]),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise RecordingError(f"{path}: malformed interval {record} ({exc})") from exc


def read_run(run_dir: Path) -> RunRecording:
    """The cameras (every ``cameras/*.mp4``) and stationary intervals of a generated run."""
    run_dir = Path(run_dir)
    videos = sorted((run_dir / "cameras").glob("*.mp4"))
    if not videos:
        raise RecordingError(f"{run_dir}: no cameras/*.mp4: not a generated run")
    cameras = tuple(_read_camera(run_dir, v) for v in videos)
    path = run_dir / "truth" / "intervals.jsonl"
    intervals = tuple(_read_interval(path, r) for r in _jsonl(path)) if path.exists() else ()
    return RunRecording(run_dir.name, run_dir, cameras, intervals)
