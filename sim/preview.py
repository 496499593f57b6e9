"""Contact sheets: a grid of a camera's frames with the 2-D ground truth drawn over them.

``forgetrace sim preview DIR`` uses ``preview_run``: for every ``DIR/cameras/<id>.mp4`` it takes
``count`` evenly spaced frames, draws the annotations of ``DIR/truth/annotations/<id>.jsonl``
(lines of ``sim.annotate.frame_record``; optional) and writes ``DIR/preview/<id>.png``. Boxes:
cranes orange, doors cyan, labelled with their id; keypoints green when visible, amber when
hidden behind something (visibility 1), none when outside the frame. Each tile is captioned with
camera, time and frame status (dropped and frozen frames are marked in red).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from sim.annotate import Annotation
from sim.video import timestamps_path

BOX_BGR = {"crane": (0, 140, 255), "door": (255, 200, 0)}
KEYPOINT_BGR = {2: (60, 230, 60), 1: (0, 190, 255)}


@dataclass(frozen=True)
class SheetFrame:
    image: NDArray[np.uint8]
    annotations: tuple[Annotation, ...]
    caption: str
    alert: bool = False
    """Mark the caption (a dropped or frozen frame)."""


def draw_annotations(
    image: NDArray[np.uint8], annotations: Sequence[Annotation], scale: float = 1.0
) -> NDArray[np.uint8]:
    """A copy of ``image`` resized by ``scale`` with boxes, ids and keypoints drawn on it."""
    resized = image if scale == 1.0 else cv2.resize(image, None, fx=scale, fy=scale)
    out: NDArray[np.uint8] = np.array(resized, dtype=np.uint8)
    for a in annotations:
        colour = BOX_BGR[a.kind]
        x0, y0, x1, y1 = (round(v * scale) for v in a.box_px)
        cv2.rectangle(out, (x0, y0), (x1, y1), colour, 1, cv2.LINE_AA)
        cv2.putText(
            out, a.object_id, (x0, max(9, y0 - 3)), cv2.FONT_HERSHEY_SIMPLEX, 0.33, colour, 1,
            cv2.LINE_AA,
        )  # fmt: skip
        for k in a.keypoints:
            if k.visibility == 0:
                continue
            centre = (round(k.x_px * scale), round(k.y_px * scale))
            cv2.circle(out, centre, 3, KEYPOINT_BGR[k.visibility], -1, cv2.LINE_AA)
            cv2.circle(out, centre, 3, (0, 0, 0), 1, cv2.LINE_AA)
    return out


def contact_sheet(
    frames: Sequence[SheetFrame], columns: int = 4, tile_width_px: int = 320
) -> NDArray[np.uint8]:
    """The frames in a grid, annotated and captioned (rows filled left to right)."""
    if not frames:
        raise ValueError("a contact sheet needs at least one frame")
    h, w = frames[0].image.shape[:2]
    scale = tile_width_px / w
    tile_h, caption_h = round(h * scale), 16
    rows = -(-len(frames) // columns)
    sheet = np.full((rows * (tile_h + caption_h), columns * tile_width_px, 3), 24, np.uint8)
    for i, frame in enumerate(frames):
        r, c = divmod(i, columns)
        top, left = r * (tile_h + caption_h), c * tile_width_px
        tile = draw_annotations(frame.image, frame.annotations, scale)
        sheet[top : top + tile_h, left : left + tile_width_px] = tile[:tile_h, :tile_width_px]
        colour = (80, 80, 255) if frame.alert else (220, 220, 220)
        cv2.putText(
            sheet, frame.caption, (left + 4, top + tile_h + 12), cv2.FONT_HERSHEY_SIMPLEX, 0.38,
            colour, 1, cv2.LINE_AA,
        )  # fmt: skip
    return sheet


def preview_camera(
    video: Path, annotations: Path | None, out: Path, count: int = 12, columns: int = 4
) -> Path:
    """Write the contact sheet of ``count`` evenly spaced frames of ``video`` to ``out``."""
    times = _read_jsonl(timestamps_path(video))
    records = {r["frame"]: r for r in _read_jsonl(annotations)} if annotations else {}
    total = len(times)
    if total == 0:
        raise ValueError(f"{video}: no frames in {timestamps_path(video)}")
    wanted = sorted({round(i * (total - 1) / max(1, count - 1)) for i in range(count)})
    capture = cv2.VideoCapture(str(video))
    if not capture.isOpened():
        raise ValueError(f"{video}: OpenCV cannot open it")
    frames, index = [], 0
    try:
        for target in wanted:
            while index < target and capture.grab():
                index += 1
            ok, image = capture.read()
            index += 1
            if not ok:
                break
            stamp = times[target]
            record = records.get(target, {})
            marks = tuple(Annotation.from_json(a) for a in record.get("annotations", []))
            caption = f"{video.stem} {stamp['time'][11:19]}Z #{target} {stamp['status']}"
            pixels = np.asarray(image, dtype=np.uint8)
            frames.append(SheetFrame(pixels, marks, caption, stamp["status"] != "ok"))
    finally:
        capture.release()
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), contact_sheet(frames, columns)):
        raise ValueError(f"{out}: cannot write the PNG")
    return out


def preview_run(run: Path, count: int = 12) -> list[Path]:
    """Contact sheets of every camera of a generated run, under ``run/preview/``."""
    written = []
    for video in sorted((run / "cameras").glob("*.mp4")):
        annotations = run / "truth" / "annotations" / f"{video.stem}.jsonl"
        out = run / "preview" / f"{video.stem}.png"
        written.append(
            preview_camera(video, annotations if annotations.exists() else None, out, count)
        )
    return written


def _read_jsonl(path: Path) -> list[dict[str, Any]]:
    with path.open(encoding="utf-8") as lines:
        return [json.loads(line) for line in lines if line.strip()]
