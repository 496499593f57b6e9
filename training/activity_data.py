"""The activity classifier's data: labelled clips cut from the twin's runs.

Each generated run knows every stationary interval of every crane (``truth/intervals.jsonl``,
found by the proposal rule on the true trajectory) and its label, grasp, release or none, with
the handling instant. For every closed interval (the product proposes only those: an interval
still open when the run ends was never finalised) and every camera that saw the crane in at
least ``MIN_VIEW_FRAMES`` of its frames, ``extract_clips`` cuts one view clip:
``workers.clips.CLIP_FRAMES`` crops sampled evenly over the frames that show the crane, each
around that frame's true crane box at the wider training window
(``workers.clips.STORED_SIDE_FACTOR``, ``STORED_SIZE``), with the crane's keypoints in crop
pixels. The true boxes are what a perfect detector gives; training jitters the window
(``training.activity_train``) so the classifier does not rely on that.

``export_activity_dataset`` writes one compressed shard per run (``<run>.npz``: ``crops``
(N, T, S, S, 3) uint8 RGB, ``keypoints`` (N, T, 3, 3) float32, ``labels`` (N,) int64) beside
``<run>.jsonl`` (one ``ClipRecord`` per clip, same order) and ``dataset.json`` (which runs are
training, validation and test). Whole runs are held out, never clips of one interval split
between sides.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Final

import cv2
import numpy as np
from numpy.typing import NDArray

from backend.domain.timestamps import format_time
from sim.annotate import Annotation, clipped_box, occluded
from sim.recording import CameraRecording, RecordedFrame, read_run
from sim.truth import StationaryInterval
from workers.clips import (
    CLIP_FRAMES,
    MIN_VIEW_FRAMES,
    STORED_SIDE_FACTOR,
    STORED_SIZE,
    crop,
    crop_window,
    sample_positions,
)
from workers.detections import CRANE_KEYPOINTS

LABELS: Final = ("grasp", "release", "none")
"""Class order of the classifier's output (the paper's primitives)."""
SPLITS: Final = ("train", "val", "test")


class ActivityDataError(RuntimeError):
    """A dataset folder or shard that cannot be read; names the file."""


@dataclass(frozen=True)
class ClipRecord:
    run: str
    crane: str
    camera: str
    label: str
    start: str
    end: str
    handling_time: str | None
    frames_seen: int
    """Frames of the interval in which this camera saw the crane (the clip samples these)."""
    times: tuple[str, ...]
    """The sampled frames' times."""
    source: str = "truth"
    """How the clip was cut: ``truth`` (the true interval and boxes, this module) or
    ``pipeline`` (a proposal of the live pipeline, ``training.pipeline_clips``)."""


@dataclass(frozen=True)
class ViewClip:
    record: ClipRecord
    crops: NDArray[np.uint8]
    """(T, S, S, 3) RGB."""
    keypoints: NDArray[np.float32]
    """(T, 3, 3): gripper centre, left and right arm tip; x, y in crop pixels, visibility."""


def visible_crane(frame: RecordedFrame, crane: str, width: int, height: int) -> Annotation | None:
    if frame.status != "ok":
        return None
    annotation = frame.crane(crane)
    if annotation is None or occluded(k.visibility for k in annotation.keypoints):
        return None
    if clipped_box(annotation.box_px, width, height) is None:
        return None
    return annotation


def _keypoints(annotation: Annotation) -> NDArray[np.float64]:
    by_name = {k.name: k for k in annotation.keypoints}
    rows = []
    for name in CRANE_KEYPOINTS:
        point = by_name.get(name)
        rows.append(
            (0.0, 0.0, 0.0) if point is None else (point.x_px, point.y_px, point.visibility)
        )
    return np.array(rows, dtype=np.float64)


def extract_clips(run_dir: Path) -> Iterator[ViewClip]:
    """Every view clip of the run's closed intervals (module docstring), camera by camera."""
    recording = read_run(run_dir)
    intervals = [i for i in recording.intervals if i.closed]
    for camera in recording.cameras:
        yield from _camera_clips(recording.name, camera, intervals)


def _camera_clips(
    run: str, camera: CameraRecording, intervals: Sequence[Any]
) -> Iterator[ViewClip]:
    width, height = camera.frame_size()
    plans: list[tuple[StationaryInterval, list[tuple[int, Annotation]]]] = []
    for interval in intervals:
        seen = []
        for frame in camera.frames:
            if interval.start <= frame.time <= interval.end:
                annotation = visible_crane(frame, interval.crane, width, height)
                if annotation is not None:
                    seen.append((frame.index, annotation))
        if len(seen) >= MIN_VIEW_FRAMES:
            picked = [seen[p] for p in sample_positions(len(seen), CLIP_FRAMES)]
            plans.append((interval, picked))
    wanted = {index for _, picked in plans for index, _ in picked}
    images = dict(camera.images(wanted))
    for interval, picked in plans:
        crops, keypoints, times = [], [], []
        for index, annotation in picked:
            window = crop_window(annotation.box_px, STORED_SIDE_FACTOR)
            rgb = cv2.cvtColor(images[index], cv2.COLOR_BGR2RGB)
            crops.append(crop(np.asarray(rgb, dtype=np.uint8), window, STORED_SIZE))
            kp = _keypoints(annotation)
            kp[:, :2] = window.to_crop(kp[:, :2], STORED_SIZE)
            keypoints.append(kp)
            times.append(format_time(camera.frames[index].time))
        record = ClipRecord(
            run=run,
            crane=interval.crane,
            camera=camera.camera_id,
            label=interval.label,
            start=format_time(interval.start),
            end=format_time(interval.end),
            handling_time=None
            if interval.handling_time is None
            else format_time(interval.handling_time),
            frames_seen=len({i for i, _ in picked}),
            times=tuple(times),
        )
        yield ViewClip(record, np.stack(crops), np.stack(keypoints).astype(np.float32))


def write_shard(out_dir: Path, run: str, clips: Sequence[ViewClip]) -> Path:
    """``<run>.npz`` and ``<run>.jsonl`` in ``out_dir`` (written whole, then renamed)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    size = STORED_SIZE
    crops = (
        np.stack([c.crops for c in clips])
        if clips
        else np.zeros((0, CLIP_FRAMES, size, size, 3), np.uint8)
    )
    keypoints = (
        np.stack([c.keypoints for c in clips])
        if clips
        else np.zeros((0, CLIP_FRAMES, 3, 3), np.float32)
    )
    labels = np.array([LABELS.index(c.record.label) for c in clips], dtype=np.int64)
    shard = out_dir / f"{run}.npz"
    partial = out_dir / f"{run}.partial.npz"
    np.savez_compressed(partial, crops=crops, keypoints=keypoints, labels=labels)
    partial.replace(shard)
    index = out_dir / f"{run}.jsonl"
    index.write_text("".join(json.dumps(asdict(c.record)) + "\n" for c in clips), encoding="utf-8")
    return shard


PIPELINE_SHARD_PREFIX: Final = "pipeline-"
"""``pipeline-<run>``: the shard of a run's clips as the live pipeline cuts them."""


def check_splits(runs: Mapping[str, Path], splits: Mapping[str, str]) -> None:
    """Every run has a split, and every split is one of ``SPLITS``; else a ValueError names it."""
    unknown = sorted(set(splits.values()) - set(SPLITS))
    if unknown:
        raise ValueError(f"unknown split(s) {unknown}; use {', '.join(SPLITS)}")
    missing = sorted(set(runs) - set(splits))
    if missing:
        raise ValueError(f"no split given for run(s) {', '.join(missing)}")


def export_activity_dataset(
    runs: Mapping[str, Path],
    out_dir: Path,
    splits: Mapping[str, str],
    progress: Callable[[str], None] | None = None,
    pipeline_clips: Callable[[Path], Iterable[ViewClip]] | None = None,
) -> dict[str, Any]:
    """One shard per run, and ``dataset.json`` naming each run's split; returns the summary.
    With ``pipeline_clips`` (``training.pipeline_clips``), each run also gets a shard
    ``pipeline-<run>`` of the clips the pipeline cuts from it, in the run's split."""
    check_splits(runs, splits)
    counts: dict[str, dict[str, int]] = {}
    shard_splits: dict[str, str] = {}
    for name, path in runs.items():
        shards: list[tuple[str, Iterable[ViewClip]]] = [(name, extract_clips(path))]
        if pipeline_clips is not None:
            shards.append((PIPELINE_SHARD_PREFIX + name, pipeline_clips(path)))
        for shard, cut in shards:
            clips = list(cut)
            write_shard(out_dir, shard, clips)
            per_label = {label: sum(c.record.label == label for c in clips) for label in LABELS}
            counts[shard] = per_label
            shard_splits[shard] = splits[name]
            if progress is not None:
                progress(f"{shard}: {len(clips)} view clips {per_label}")
    summary = {"runs": shard_splits, "clips": counts, "labels": LABELS}
    (out_dir / "dataset.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return summary


def _record(data: dict[str, Any]) -> ClipRecord:
    return ClipRecord(**{**data, "times": tuple(data["times"])})


@dataclass(frozen=True)
class ClipSet:
    crops: NDArray[np.uint8]
    keypoints: NDArray[np.float32]
    labels: NDArray[np.int64]
    records: tuple[ClipRecord, ...]

    def __len__(self) -> int:
        return len(self.labels)


def has_split(dataset: Path, split: str) -> bool:
    """Whether ``dataset.json`` puts any run in ``split`` (False for an unreadable manifest)."""
    try:
        summary = json.loads((dataset / "dataset.json").read_text(encoding="utf-8"))
        return split in summary["runs"].values()
    except (OSError, ValueError, KeyError, AttributeError):
        return False


def read_clips(dataset: Path, split: str) -> ClipSet:
    """All clips of the runs that ``dataset.json`` puts in ``split``."""
    manifest = dataset / "dataset.json"
    try:
        summary = json.loads(manifest.read_text(encoding="utf-8"))
        runs = [name for name, side in summary["runs"].items() if side == split]
    except (OSError, ValueError, KeyError, AttributeError) as exc:
        raise ActivityDataError(f"{manifest}: not an activity dataset ({exc})") from exc
    crops, keypoints, labels, records = [], [], [], []
    for name in runs:
        shard = dataset / f"{name}.npz"
        try:
            with np.load(shard) as data:
                crops.append(data["crops"])
                keypoints.append(data["keypoints"])
                labels.append(data["labels"])
            lines = (dataset / f"{name}.jsonl").read_text(encoding="utf-8").splitlines()
            shard_records = [_record(json.loads(x)) for x in lines if x.strip()]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ActivityDataError(f"{shard}: cannot read the shard ({exc})") from exc
        if len(shard_records) != len(labels[-1]):
            raise ActivityDataError(
                f"{shard}: {len(labels[-1])} clips but {name}.jsonl lists {len(shard_records)}"
            )
        records.extend(shard_records)
    if not runs:
        raise ActivityDataError(f"{manifest}: no run in split {split!r}")
    return ClipSet(
        np.concatenate(crops),
        np.concatenate(keypoints),
        np.concatenate(labels),
        tuple(records),
    )


def read_training_clips(datasets: Sequence[Path]) -> ClipSet:
    """The training split of every dataset in ``datasets``, each clip once.

    Datasets cut from the same days share clips: the truth-cut ones are identical, and so is
    every stand two proposal rules make alike. A clip whose record is already in an earlier
    dataset (the same run, crane, camera, interval and sampled frames, cut the same way) is
    left out, so training on several datasets does not count their common clips twice."""
    if not datasets:
        raise ActivityDataError("no dataset to train on")
    sets = [read_clips(dataset, "train") for dataset in datasets]
    if len(sets) == 1:
        return sets[0]
    seen: set[ClipRecord] = set()
    kept: list[NDArray[np.int64]] = []
    for clips in sets:
        fresh = [i for i, record in enumerate(clips.records) if record not in seen]
        seen.update(clips.records)
        kept.append(np.array(fresh, dtype=np.int64))
    return ClipSet(
        np.concatenate([c.crops[k] for c, k in zip(sets, kept, strict=True)]),
        np.concatenate([c.keypoints[k] for c, k in zip(sets, kept, strict=True)]),
        np.concatenate([c.labels[k] for c, k in zip(sets, kept, strict=True)]),
        tuple(c.records[i] for c, k in zip(sets, kept, strict=True) for i in k),
    )
