"""One camera's video as a plant's recorder would keep it: an H.264 MP4 and its frame times.

``VideoWriter`` pipes raw BGR frames into ffmpeg (libx264, yuv420p, no B-frames, a keyframe
every ``keyframe_interval`` frames so an RTSP re-stream can start anywhere soon; NOTES.md,
"Video and RTSP") at the camera's frame rate, and writes beside the video a timestamps file
``<video stem>.frames.jsonl``: one line per frame, ``{"frame": i, "time": ISO, "status":
"ok"|"dropped"|"frozen"}``.

Every instant gets a frame, so the video keeps a constant frame rate and frame i is at
start + i / fps for any reader (a file, or an RTSP stream with no side channel). A dropped frame
is written black (all zeros: no real frame of the shop is, it always has noise and light), and
the timestamps file names it; a frozen frame is the last good frame again.

The default x264 preset is ``ultrafast``: about 3.5 ms of CPU per noisy 640 x 480 frame here,
~43 KiB a frame at 1 FPS (~350 kbit/s, a CCTV-like rate); ``veryfast`` makes files 40 %
smaller for about three times the CPU (measured on this 2-core machine, see bench/render.py).
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import tempfile
from dataclasses import dataclass
from datetime import datetime
from fractions import Fraction
from pathlib import Path
from types import TracebackType
from typing import IO

import numpy as np
from numpy.typing import NDArray

from backend.domain.timestamps import format_time
from sim.effects import FrameStatus

FFMPEG = "/usr/bin/ffmpeg"


class VideoError(RuntimeError):
    """ffmpeg could not be started or failed while encoding; the message carries its stderr."""


@dataclass(frozen=True)
class VideoSummary:
    video: Path
    timestamps: Path
    frames: int
    dropped: int
    frozen: int


def timestamps_path(video: Path) -> Path:
    return video.with_name(video.stem + ".frames.jsonl")


class VideoWriter:
    """Encodes frames of one size into ``path`` (H.264 MP4) and logs their times and status."""

    def __init__(
        self,
        path: Path,
        width_px: int,
        height_px: int,
        fps: float,
        keyframe_interval: int = 10,
        crf: int = 23,
        preset: str = "ultrafast",
        ffmpeg: str = FFMPEG,
    ) -> None:
        if width_px % 2 or height_px % 2:
            raise ValueError(f"yuv420p needs even frame sizes, got {width_px}x{height_px}")
        self.path, self.width, self.height = Path(path), width_px, height_px
        self.path.parent.mkdir(parents=True, exist_ok=True)
        rate = Fraction(fps).limit_denominator(1001)
        command = [
            ffmpeg, "-hide_banner", "-loglevel", "error", "-y",
            "-f", "rawvideo", "-pix_fmt", "bgr24", "-s", f"{width_px}x{height_px}",
            "-r", f"{rate.numerator}/{rate.denominator}", "-i", "-",
            "-an", "-c:v", "libx264", "-preset", preset, "-crf", str(crf),
            "-g", str(keyframe_interval), "-keyint_min", str(keyframe_interval),
            "-sc_threshold", "0", "-bf", "0", "-pix_fmt", "yuv420p",
            "-movflags", "+faststart", str(self.path),
        ]  # fmt: skip
        self._stderr = tempfile.TemporaryFile()  # noqa: SIM115 (lives as long as the writer)
        try:
            self._process = subprocess.Popen(
                command, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=self._stderr
            )
        except OSError as exc:
            self._stderr.close()
            raise VideoError(f"cannot start ffmpeg ({ffmpeg}): {exc}") from exc
        self._log: IO[str] = timestamps_path(self.path).open("w", encoding="utf-8")
        self.frames = 0
        self._counts = {"dropped": 0, "frozen": 0}

    def write(self, image: NDArray[np.uint8], time: datetime, status: FrameStatus = "ok") -> None:
        """Append one frame (BGR, the writer's size) shown at ``time``."""
        if image.shape != (self.height, self.width, 3) or image.dtype != np.uint8:
            raise ValueError(
                f"frame must be ({self.height}, {self.width}, 3) uint8, got {image.shape} "
                f"{image.dtype}"
            )
        stdin = self._process.stdin
        assert stdin is not None
        try:
            stdin.write(np.ascontiguousarray(image).tobytes())
        except BrokenPipeError as exc:
            raise VideoError(f"ffmpeg stopped while writing {self.path}: {self._errors()}") from exc
        record = {"frame": self.frames, "time": format_time(time), "status": status}
        self._log.write(json.dumps(record) + "\n")
        self.frames += 1
        if status in self._counts:
            self._counts[status] += 1

    def close(self) -> VideoSummary:
        """Finish the file; raises ``VideoError`` if ffmpeg failed."""
        if self._process.stdin is not None and not self._process.stdin.closed:
            with contextlib.suppress(BrokenPipeError):
                self._process.stdin.close()
        code = self._process.wait()
        self._log.close()
        errors = self._errors()
        self._stderr.close()
        if code != 0:
            raise VideoError(f"ffmpeg failed with exit code {code} for {self.path}: {errors}")
        return VideoSummary(
            self.path,
            timestamps_path(self.path),
            self.frames,
            self._counts["dropped"],
            self._counts["frozen"],
        )

    def _errors(self) -> str:
        self._stderr.seek(0)
        return self._stderr.read().decode("utf-8", "replace").strip() or "(no message)"

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if kind is None:
            self.close()
        else:  # do not hide the original error behind ffmpeg's complaint
            self._process.kill()
            self._process.wait()
            self._log.close()
            self._stderr.close()
