"""Training datasets from generated twin runs (issue 3, item 6): pose images and activity clips.

Both exporters read run directories as ``forgetrace sim generate`` writes them (``sim.recording``:
``cameras/<cam>.mp4`` + ``<cam>.frames.jsonl``, ``truth/annotations/<cam>.jsonl`` with one
``sim.annotate.frame_record`` per frame, ``truth/intervals.jsonl``), decode the videos with
OpenCV in one sequential pass per camera, write ``summary.json`` (counts) beside the dataset,
and split by run: a whole run goes to ``train`` or to ``val``, never frames of one run to both,
so ``val`` measures generalisation to an unseen day (``RunSplit``).

**YOLO pose** (``export_yolo_pose``; the Ultralytics format, the pose model of issue 4, paper
4.2.1): ``images/{train,val}/<run>_<cam>_<frame>.jpg``, ``labels/{train,val}/<same stem>.txt``
with one line per object, ``class cx cy w h`` then three keypoints ``x y v``, all normalised to
[0, 1] by the image size (v = 0 outside the frame, written ``0 0 0``; 1 in the frame but hidden;
2 visible), and ``data.yaml`` (``path``, ``train``, ``val``, ``names``, ``kpt_shape: [3, 3]``,
``flip_idx: [0, 2, 1]``). Ultralytics allows one ``kpt_shape`` per dataset, so both classes get
three keypoint slots laid out so that one ``flip_idx`` is right for both:

- class 0 ``crane``: [gripper centre, left arm tip, right arm tip];
- class 1 ``furnace_door``: [padding ``0 0 0``, left edge, right edge].

A horizontal flip keeps slot 0 (the gripper centre, or the padding) and swaps the left and right
slots. Frames whose status is ``dropped`` (black) or ``frozen`` (a repeated old image: a
duplicate at best) are skipped; ``include_dropped`` keeps the dropped ones as background images
with empty label files. A crane's box is the projection of its whole gripper assembly, or with
``boxes="visible"`` the box around what the image shows of it (``Annotation.labelled_box``; a
crane nothing of which shows is then left out). Boxes are clipped to the frame; an object with
nothing left in it is dropped, and so is one the camera cannot see (``Annotation.occluded``: all
its keypoints in the frame hidden, as the far crane behind the near one's bridge).

**Activity clips** (``export_activity_clips``; the classifier of issue 5, paper 3.2.2, eq. 7-11):
for every closed stationary interval of ``truth/intervals.jsonl`` and every camera that saw the
crane during it, one clip. A camera saw it when, in at least ``min_seen`` of the interval's frames,
the frame is ``ok`` and the crane annotated with its three keypoints in the frame, and in at least
``min_visible`` one of them is visible, not hidden behind other geometry (a crane behind the other
crane's bridge all along is left out; one whose tongs reach into a furnace, visible as it comes
and goes, is kept: the classifier must learn furnace handling too). The clip is
``clips/<id>.npz`` of ``clip_frames`` frames sampled evenly over [start, end] (an unseen sample
is replaced by the nearest seen frame). The crop is one square window for the whole clip: the
union of the crane's boxes over the interval, expanded by ``margin`` of its size on every side,
at least ``min_crop_px``, shifted to lie inside the frame, resized to ``size`` x ``size``; one
window (not one per frame) keeps the hoist's lowering and lifting visible, which is what tells
a grasp from a pause. Arrays: ``frames`` uint8 (T, S, S, 3) RGB; ``heatmaps`` float32 (T, S, S),
the KPGA target of eq. 11: per frame the maximum of Gaussian blobs (``heatmap_sigma_px``, peak
1) at the crane's keypoints with visibility > 0; ``keypoints`` float32 (T, 3, 3) (x, y in crop
pixels, v); ``label`` (0 grasp, 1 release, 2 none); ``handling_index`` (the sample nearest the
true handling instant, -1 for none); metadata (``run``, ``camera``, ``crane``, ``start``,
``end``, ``times``, ``frame_indices``, ``crop_box_px``, ``interval_id``, ``cause``). The views
of one interval share an ``interval_id`` so a trainer can fuse them. ``index.jsonl`` has one
line per clip with its split. Pixel coordinates follow OpenCV: integers are pixel centres.
"""

from __future__ import annotations

import bisect
import hashlib
import json
import math
import re
import shutil
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray

from backend.domain.timestamps import format_time
from sim.annotate import CRANE_KEYPOINTS, Annotation, BoxKind, clipped_box
from sim.recording import (
    LABELS,
    CameraRecording,
    RecordedFrame,
    RecordingError,
    RunRecording,
    read_run,
)
from sim.truth import StationaryInterval

Split = Literal["train", "val"]
SPLITS: tuple[Split, ...] = ("train", "val")
CLASS_NAMES: dict[int, str] = {0: "crane", 1: "furnace_door"}
CLASS_IDS: dict[str, int] = {"crane": 0, "door": 1}
"""Annotation kind -> YOLO class id."""
KEYPOINT_SLOTS: dict[str, tuple[str | None, str, str]] = {
    "crane": ("gripper_centre", "left_arm_tip", "right_arm_tip"),
    "door": (None, "left_edge", "right_edge"),
}
"""Which annotation keypoint fills each of the three slots (None: padding ``0 0 0``)."""
KPT_SHAPE = (3, 3)
FLIP_IDX = (0, 2, 1)


class DatasetError(RuntimeError):
    """A run that cannot be read or an output that cannot be written; names the file."""


@dataclass(frozen=True)
class RunSplit:
    """Which runs go to ``val``: the names in ``val_runs``, or else ``val_fraction`` of them,
    chosen by the SHA-256 of the run's name (stable, independent of the order given). With two
    runs or more and a fraction above 0, both splits get at least one; a single run is train."""

    val_fraction: float = 0.2
    val_runs: tuple[str, ...] | None = None

    def assign(self, names: Sequence[str]) -> dict[str, Split]:
        if self.val_runs is not None:
            unknown = sorted(set(self.val_runs) - set(names))
            if unknown:
                raise DatasetError(f"validation runs not among the runs given: {unknown}")
            return {n: ("val" if n in self.val_runs else "train") for n in names}
        if not 0.0 <= self.val_fraction < 1.0:
            raise DatasetError(f"val_fraction must be in [0, 1), got {self.val_fraction:g}")
        count = round(self.val_fraction * len(names))
        if self.val_fraction > 0 and len(names) >= 2:
            count = min(max(count, 1), len(names) - 1)
        ranked = sorted(names, key=lambda n: hashlib.sha256(n.encode()).hexdigest())
        chosen = set(ranked[:count])
        return {n: ("val" if n in chosen else "train") for n in names}


def read_runs(run_dirs: Sequence[Path]) -> list[RunRecording]:
    """The runs, read; distinct folder names (they name the dataset's files)."""
    if not run_dirs:
        raise DatasetError("no runs given")
    try:
        runs = [read_run(Path(d)) for d in run_dirs]
    except RecordingError as exc:
        raise DatasetError(str(exc)) from exc
    names = Counter(r.name for r in runs)
    twice = sorted(n for n, c in names.items() if c > 1)
    if twice:
        raise DatasetError(f"runs must have distinct folder names: {twice}")
    return runs


def _prepare(out: Path, owned: Sequence[str], overwrite: bool) -> None:
    """Make ``out`` ready: refuse to mix datasets, or remove the ``owned`` entries first."""
    present = [name for name in owned if (out / name).exists()]
    if present and not overwrite:
        raise DatasetError(
            f"{out} already holds a dataset ({', '.join(present)}); choose another folder or "
            "overwrite it"
        )
    try:
        out.mkdir(parents=True, exist_ok=True)
        for name in present:
            target = out / name
            if target.is_dir():
                shutil.rmtree(target)
            else:
                target.unlink()
    except OSError as exc:
        raise DatasetError(f"{out}: cannot prepare the output: {exc.strerror or exc}") from exc


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", text)


def _write_json(path: Path, data: Any) -> None:
    path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")


# --- YOLO pose -------------------------------------------------------------------------------


@dataclass
class YoloPoseSummary:
    runs: dict[str, Split] = field(default_factory=dict)
    images: dict[str, int] = field(default_factory=lambda: dict.fromkeys(SPLITS, 0))
    backgrounds: dict[str, int] = field(default_factory=lambda: dict.fromkeys(SPLITS, 0))
    objects: dict[str, dict[str, int]] = field(
        default_factory=lambda: {s: dict.fromkeys(CLASS_NAMES.values(), 0) for s in SPLITS}
    )
    skipped_frames: dict[str, int] = field(default_factory=lambda: {"dropped": 0, "frozen": 0})

    def to_json(self) -> dict[str, Any]:
        return {
            "format": "yolo-pose",
            "runs": self.runs,
            "images": self.images,
            "backgrounds": self.backgrounds,
            "objects": self.objects,
            "skipped_frames": self.skipped_frames,
        }


def yolo_label_lines(
    annotations: Sequence[Annotation],
    width_px: int,
    height_px: int,
    boxes: BoxKind = "projected",
) -> list[str]:
    """The label file's lines for one image (see the module docstring for the layout)."""
    lines = []
    for a in annotations:
        if a.occluded:
            continue
        labelled = a.labelled_box(boxes)
        box = clipped_box(labelled, width_px, height_px) if labelled is not None else None
        if box is None:
            continue
        x0, y0, x1, y1 = box
        by_name = {k.name: k for k in a.keypoints}
        values = [
            (x0 + x1) / 2 / width_px,
            (y0 + y1) / 2 / height_px,
            (x1 - x0) / width_px,
            (y1 - y0) / height_px,
        ]
        fields = [str(CLASS_IDS[a.kind])] + [f"{v:.6f}" for v in values]
        for slot in KEYPOINT_SLOTS[a.kind]:
            point = by_name.get(slot) if slot is not None else None
            if point is None or point.visibility == 0:
                fields += ["0.000000", "0.000000", "0"]
                continue
            u = min(max(point.x_px / width_px, 0.0), 1.0)
            v = min(max(point.y_px / height_px, 0.0), 1.0)
            fields += [f"{u:.6f}", f"{v:.6f}", str(point.visibility)]
        lines.append(" ".join(fields))
    return lines


def data_yaml(out: Path) -> str:
    """``data.yaml`` for Ultralytics (and ``forgetrace train pose``)."""
    header = (
        "# forgetrace twin pose dataset (sim.datasets). Keypoint slots per class:\n"
        "#   0 crane:        gripper_centre, left_arm_tip, right_arm_tip\n"
        "#   1 furnace_door: padding (0 0 0), left_edge, right_edge\n"
        "# A horizontal flip keeps slot 0 and swaps slots 1 and 2 (flip_idx).\n"
    )
    body = {
        "path": str(out.resolve()),
        "train": "images/train",
        "val": "images/val",
        "names": dict(CLASS_NAMES),
        "kpt_shape": list(KPT_SHAPE),
        "flip_idx": list(FLIP_IDX),
        "keypoint_slots": {
            CLASS_NAMES[CLASS_IDS[kind]]: [s or "padding" for s in slots]
            for kind, slots in KEYPOINT_SLOTS.items()
        },
    }
    return header + yaml.safe_dump(body, sort_keys=False)


def export_yolo_pose(
    run_dirs: Sequence[Path],
    out: Path,
    split: RunSplit | None = None,
    every_nth: int = 1,
    include_dropped: bool = False,
    image_format: Literal["jpg", "png"] = "jpg",
    overwrite: bool = False,
    boxes: BoxKind = "projected",
) -> YoloPoseSummary:
    """Write the runs' frames as an Ultralytics YOLO pose dataset into ``out``."""
    if every_nth < 1:
        raise DatasetError(f"every_nth must be at least 1, got {every_nth}")
    out = Path(out)
    runs = read_runs(run_dirs)
    summary = YoloPoseSummary(runs=(split or RunSplit()).assign([r.name for r in runs]))
    _prepare(out, ("images", "labels", "data.yaml", "summary.json"), overwrite)
    for s in SPLITS:
        (out / "images" / s).mkdir(parents=True)
        (out / "labels" / s).mkdir(parents=True)
    params = [cv2.IMWRITE_JPEG_QUALITY, 95] if image_format == "jpg" else []
    for run in runs:
        part = summary.runs[run.name]
        for camera in run.cameras:
            wanted: dict[int, RecordedFrame] = {}
            for frame in camera.frames[::every_nth]:
                if frame.status == "ok" or (frame.status == "dropped" and include_dropped):
                    wanted[frame.index] = frame
                else:
                    summary.skipped_frames[frame.status] += 1
            for index, image in camera.images(wanted):
                frame = wanted[index]
                stem = f"{_safe(run.name)}_{_safe(camera.camera_id)}_{index:06d}"
                height, width = image.shape[:2]
                shown = frame.annotations if frame.status == "ok" else ()
                lines = yolo_label_lines(shown, width, height, boxes)
                target = out / "images" / part / f"{stem}.{image_format}"
                if not cv2.imwrite(str(target), image, params):
                    raise DatasetError(f"{target}: OpenCV could not write the image")
                text = "".join(line + "\n" for line in lines)
                (out / "labels" / part / f"{stem}.txt").write_text(text, encoding="utf-8")
                summary.images[part] += 1
                summary.backgrounds[part] += not lines
                for line in lines:
                    summary.objects[part][CLASS_NAMES[int(line.split()[0])]] += 1
    (out / "data.yaml").write_text(data_yaml(out), encoding="utf-8")
    _write_json(out / "summary.json", summary.to_json())
    return summary


# --- activity clips --------------------------------------------------------------------------


@dataclass
class ActivityClipSummary:
    runs: dict[str, Split] = field(default_factory=dict)
    clips: dict[str, dict[str, int]] = field(
        default_factory=lambda: {s: dict.fromkeys(LABELS, 0) for s in SPLITS}
    )
    intervals: dict[str, int] = field(default_factory=lambda: dict.fromkeys(LABELS, 0))
    """Closed intervals that got at least one clip, per label."""
    unseen_intervals: int = 0
    """Closed intervals that no camera saw well enough."""
    open_intervals: int = 0

    def to_json(self) -> dict[str, Any]:
        return {
            "format": "activity-clips",
            "runs": self.runs,
            "clips": self.clips,
            "intervals": self.intervals,
            "unseen_intervals": self.unseen_intervals,
            "open_intervals": self.open_intervals,
        }


def sample_positions(count: int, samples: int) -> list[int]:
    """``samples`` positions spread evenly over 0..count-1, both ends included (repeats when
    there are fewer frames than samples)."""
    if count < 1 or samples < 1:
        raise ValueError("need at least one frame and one sample")
    return [round(p) for p in np.linspace(0, count - 1, samples)]


def square_crop(
    box_px: tuple[float, float, float, float],
    margin: float,
    width_px: int,
    height_px: int,
    min_side_px: int = 1,
) -> tuple[int, int, int]:
    """(x0, y0, side) of the square around ``box_px`` expanded by ``margin`` of its larger side
    on every side, at least ``min_side_px``, moved (not cut) to lie inside the frame."""
    x0, y0, x1, y1 = box_px
    side = max(x1 - x0, y1 - y0) * (1 + 2 * margin)
    side_px = min(max(math.ceil(side), min_side_px, 1), width_px, height_px)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    left = min(max(round(cx - side_px / 2), 0), width_px - side_px)
    top = min(max(round(cy - side_px / 2), 0), height_px - side_px)
    return left, top, side_px


def to_crop(x_px: float, y_px: float, crop: tuple[int, int, int], size: int) -> tuple[float, float]:
    """A frame pixel in the crop resized to ``size`` (pixel centres on integers, as cv2.resize)."""
    left, top, side = crop
    scale = size / side
    return (x_px - left + 0.5) * scale - 0.5, (y_px - top + 0.5) * scale - 0.5


def keypoint_heatmap(
    points: Sequence[tuple[float, float]], size: int, sigma_px: float
) -> NDArray[np.float32]:
    """(size, size) float32: the maximum of unit Gaussians at ``points`` (zeros if none)."""
    grid = np.arange(size, dtype=np.float32)
    heatmap = np.zeros((size, size), np.float32)
    for x, y in points:
        gx = np.exp(-((grid - x) ** 2) / (2 * sigma_px**2))
        gy = np.exp(-((grid - y) ** 2) / (2 * sigma_px**2))
        np.maximum(heatmap, np.outer(gy, gx).astype(np.float32), out=heatmap)
    return heatmap


@dataclass(frozen=True)
class ClipSettings:
    clip_frames: int = 16
    """Frames per clip (the paper's 20, scaled down)."""
    size_px: int = 112
    """Side of the square clip frames."""
    margin: float = 0.25
    """The crop reaches this share of the crane's box size beyond it on every side."""
    min_seen: float = 0.6
    """Share of an interval's frames in which a camera must have the crane in the frame."""
    min_visible: float = 0.1
    """Share of them in which one of its keypoints must be visible (not hidden: a crane behind
    another's bridge all along is left out; one reaching into a furnace is kept)."""
    min_crop_px: int = 32
    heatmap_sigma_px: float = 3.0

    def check(self) -> None:
        if (
            self.clip_frames < 1
            or self.size_px < 8
            or self.margin < 0
            or not 0 < self.min_seen <= 1
            or not 0 <= self.min_visible <= 1
            or self.min_crop_px < 1
            or self.heatmap_sigma_px <= 0
        ):
            raise DatasetError(f"bad clip settings: {self}")


def _in_view(annotation: Annotation | None) -> bool:
    return annotation is not None and all(k.visibility > 0 for k in annotation.keypoints)


def _visible(annotation: Annotation) -> bool:
    return any(k.visibility == 2 for k in annotation.keypoints)


@dataclass
class _Clip:
    """A clip being filled during a camera's decoding pass."""

    clip_id: str
    interval_id: str
    interval: StationaryInterval
    frames: list[RecordedFrame]
    crop: tuple[int, int, int]
    seen_fraction: float
    visible_fraction: float
    images: NDArray[np.uint8]


def _plan_clip(
    run: RunRecording,
    camera: CameraRecording,
    interval: StationaryInterval,
    frame_size: tuple[int, int],
    settings: ClipSettings,
) -> _Clip | None:
    """The clip of ``interval`` seen by ``camera``, or None when it did not see the crane."""
    times = camera.times
    inside = camera.frames[
        bisect.bisect_left(times, interval.start) : bisect.bisect_right(times, interval.end)
    ]
    if not inside:
        return None
    seen = []
    for f in inside:
        annotation = f.crane(interval.crane) if f.status == "ok" else None
        if annotation is not None and _in_view(annotation):
            seen.append((f, annotation))
    seen_fraction = len(seen) / len(inside)
    visible_fraction = sum(_visible(a) for _, a in seen) / len(inside)
    if not seen or seen_fraction < settings.min_seen or visible_fraction < settings.min_visible:
        return None
    seen_at = np.array([f.index for f, _ in seen])
    chosen = [
        seen[int(np.argmin(np.abs(seen_at - inside[p].index)))][0]
        for p in sample_positions(len(inside), settings.clip_frames)
    ]
    boxes = np.array([a.box_px for _, a in seen])
    x0, y0 = boxes[:, :2].min(axis=0)
    x1, y1 = boxes[:, 2:].max(axis=0)
    crop = square_crop(
        (x0, y0, x1, y1), settings.margin, *frame_size, min_side_px=settings.min_crop_px
    )
    interval_id = f"{_safe(run.name)}_{_safe(interval.crane)}_{interval.start:%Y%m%dT%H%M%S}"
    size = settings.size_px
    return _Clip(
        f"{interval_id}_{_safe(camera.camera_id)}",
        interval_id,
        interval,
        chosen,
        crop,
        seen_fraction,
        visible_fraction,
        np.zeros((settings.clip_frames, size, size, 3), np.uint8),
    )


def _fill(clip: _Clip, slot: int, image: NDArray[np.uint8]) -> None:
    left, top, side = clip.crop
    size = clip.images.shape[1]
    crop = image[top : top + side, left : left + side]
    shrink = cv2.INTER_AREA if side > size else cv2.INTER_LINEAR
    resized = cv2.resize(crop, (size, size), interpolation=shrink)
    clip.images[slot] = cv2.cvtColor(resized, cv2.COLOR_BGR2RGB)


def _write_clip(
    clip: _Clip, run: RunRecording, camera: CameraRecording, path: Path, sigma_px: float
) -> int:
    """Save ``clip`` (images filled) with heatmaps and metadata; returns its handling index."""
    interval = clip.interval
    size = clip.images.shape[1]
    keypoints = np.zeros((len(clip.frames), len(CRANE_KEYPOINTS), 3), np.float32)
    heatmaps = np.zeros((len(clip.frames), size, size), np.float32)
    for t, frame in enumerate(clip.frames):
        annotation = frame.crane(interval.crane)
        assert annotation is not None  # only frames with the crane in view are sampled
        for j, point in enumerate(annotation.keypoints):
            x, y = to_crop(point.x_px, point.y_px, clip.crop, size)
            keypoints[t, j] = (x, y, point.visibility)
        marks = [(float(x), float(y)) for x, y, v in keypoints[t] if v > 0]
        heatmaps[t] = keypoint_heatmap(marks, size, sigma_px)
    handling_index = -1
    if interval.handling_time is not None:
        gaps = [abs((f.time - interval.handling_time).total_seconds()) for f in clip.frames]
        handling_index = int(np.argmin(gaps))
    left, top, side = clip.crop
    handling = format_time(interval.handling_time) if interval.handling_time else ""
    np.savez_compressed(
        path,
        frames=clip.images,
        heatmaps=heatmaps,
        keypoints=keypoints,
        label=np.int64(LABELS.index(interval.label)),
        handling_index=np.int64(handling_index),
        frame_indices=np.array([f.index for f in clip.frames], np.int64),
        times=np.array([format_time(f.time) for f in clip.frames]),
        crop_box_px=np.array([left, top, left + side, top + side], np.int64),
        run=np.array(run.name),
        camera=np.array(camera.camera_id),
        crane=np.array(interval.crane),
        start=np.array(format_time(interval.start)),
        end=np.array(format_time(interval.end)),
        handling_time=np.array(handling),
        interval_id=np.array(clip.interval_id),
        cause=np.array(interval.cause),
    )
    return handling_index


def _index_line(
    clip: _Clip, run: RunRecording, camera: CameraRecording, part: Split, handling_index: int
) -> dict[str, Any]:
    interval = clip.interval
    return {
        "clip": clip.clip_id,
        "interval_id": clip.interval_id,
        "path": f"clips/{clip.clip_id}.npz",
        "split": part,
        "run": run.name,
        "camera": camera.camera_id,
        "crane": interval.crane,
        "label": interval.label,
        "label_index": LABELS.index(interval.label),
        "cause": interval.cause,
        "start": format_time(interval.start),
        "end": format_time(interval.end),
        "duration_s": interval.duration_s,
        "handling_time": format_time(interval.handling_time) if interval.handling_time else None,
        "handling_index": handling_index,
        "frames": len(clip.frames),
        "seen_fraction": round(clip.seen_fraction, 4),
        "visible_fraction": round(clip.visible_fraction, 4),
        "crop_side_px": clip.crop[2],
    }


def export_activity_clips(
    run_dirs: Sequence[Path],
    out: Path,
    split: RunSplit | None = None,
    clip_frames: int = 16,
    size: int = 112,
    margin: float = 0.25,
    min_seen: float = 0.6,
    min_visible: float = 0.1,
    min_crop_px: int = 32,
    heatmap_sigma_px: float = 3.0,
    overwrite: bool = False,
) -> ActivityClipSummary:
    """Write a clip per closed stationary interval and camera that saw it (module docstring;
    the knobs are ``ClipSettings``'s)."""
    settings = ClipSettings(
        clip_frames, size, margin, min_seen, min_visible, min_crop_px, heatmap_sigma_px
    )
    settings.check()
    out = Path(out)
    runs = read_runs(run_dirs)
    summary = ActivityClipSummary(runs=(split or RunSplit()).assign([r.name for r in runs]))
    _prepare(out, ("clips", "index.jsonl", "summary.json"), overwrite)
    (out / "clips").mkdir()
    index_lines: list[dict[str, Any]] = []
    for run in runs:
        part = summary.runs[run.name]
        closed = [i for i in run.intervals if i.closed]
        summary.open_intervals += len(run.intervals) - len(closed)
        clipped: set[int] = set()
        for camera in run.cameras:
            frame_size = camera.frame_size()
            planned = [
                (n, clip)
                for n, interval in enumerate(closed)
                if (clip := _plan_clip(run, camera, interval, frame_size, settings)) is not None
            ]
            wanted: dict[int, list[tuple[int, int]]] = {}
            for n, clip in planned:
                for slot, frame in enumerate(clip.frames):
                    wanted.setdefault(frame.index, []).append((n, slot))
            pending = {n: len({f.index for f in clip.frames}) for n, clip in planned}
            clips = dict(planned)
            for index, image in camera.images(wanted):
                for n, slot in wanted[index]:
                    _fill(clips[n], slot, image)
                for n in {n for n, _ in wanted[index]}:
                    pending[n] -= 1
                    if pending[n]:
                        continue
                    clip = clips.pop(n)  # complete: write it now, so few clips are ever held
                    path = out / "clips" / f"{clip.clip_id}.npz"
                    handling_index = _write_clip(clip, run, camera, path, settings.heatmap_sigma_px)
                    index_lines.append(_index_line(clip, run, camera, part, handling_index))
                    summary.clips[part][clip.interval.label] += 1
                    clipped.add(n)
        for n in clipped:
            summary.intervals[closed[n].label] += 1
        summary.unseen_intervals += len(closed) - len(clipped)
    index_lines.sort(key=lambda line: (line["run"], line["start"], line["crane"], line["camera"]))
    text = "".join(json.dumps(line) + "\n" for line in index_lines)
    (out / "index.jsonl").write_text(text, encoding="utf-8")
    _write_json(out / "summary.json", summary.to_json())
    return summary
