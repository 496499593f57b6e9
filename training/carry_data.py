"""The carry classifier's data: single crane crops from the twin's runs, labelled laden or empty.

Whether a crane carries a workpiece shows in its crop: a piece in the tongs (glowing when it
comes out of a furnace, dark grey from the yard) and tongs closed round it, where an empty
crane's hang open. The truth of every run says, second by second, what each crane holds and
what it is doing (``truth/cranes.jsonl``). ``extract_run`` cuts, for every camera and every
frame whose annotations show a crane (``training.activity_data``'s visibility rule), one crop
around the true box at the wider training window (``workers.clips.STORED_SIDE_FACTOR``,
``STORED_SIZE``, as the activity clips are stored), labelled with ``holding``, but only while
the crane's hoist is up (``LABELLED_DOINGS``): while it grasps or releases, the tongs are at
the piece and the crop shows the handling, not the load. The witness that reads these crops
at inference looks only before a stand and after it (``workers.carrying``).

Parked cranes stand for most of a day; every ``PARKED_EVERY``-th of their frames is kept so
that they do not drown the rest.

``export_carry_dataset`` writes one shard per run (``<run>.npz``: ``crops`` (N, S, S, 3) uint8
RGB, ``carrying`` (N,) uint8) beside ``<run>.jsonl`` (one ``CropRecord`` per crop),
``<run>.stands.jsonl`` (one ``StandRecord`` per closed stationary interval of the truth: what
the witness is asked about) and ``dataset.json`` (each run's split). Whole runs are held out.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Final

import cv2
import numpy as np
from numpy.typing import NDArray

from backend.domain.timestamps import format_time, parse_time
from sim.recording import CameraRecording, RunRecording, read_run
from training.activity_data import check_splits, visible_crane
from workers.clips import STORED_SIDE_FACTOR, STORED_SIZE, crop, crop_window

LABELLED_DOINGS: Final = frozenset(
    {
        "travel",
        "loaded-stop",
        "idle-wait",
        "rail-wait",
        "yield",
        "door-wait",
        "reach-in",
        "reach-out",
        "parked",
    }
)
"""The twin crane's activities (``truth/cranes.jsonl``, ``doing``) with its hoist up."""
PARKED_EVERY: Final = 10


class CarryDataError(RuntimeError):
    """A carry dataset that cannot be read; names the file."""


@dataclass(frozen=True)
class CropRecord:
    run: str
    camera: str
    crane: str
    time: str
    doing: str
    carrying: bool


@dataclass(frozen=True)
class StandRecord:
    """A closed stationary interval of the truth, and what its crane held as it began and ended."""

    run: str
    crane: str
    start: str
    end: str
    label: str
    carrying_before: bool
    carrying_after: bool


@dataclass(frozen=True)
class CarryCrop:
    record: CropRecord
    crop: NDArray[np.uint8]
    """(S, S, 3) RGB at the stored window."""


def _crane_states(run_dir: Path) -> dict[tuple[str, str], tuple[str, bool]]:
    """(time, crane) -> (doing, holding) from the run's truth."""
    path = run_dir / "truth" / "cranes.jsonl"
    states: dict[tuple[str, str], tuple[str, bool]] = {}
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise CarryDataError(f"{path}: cannot read the crane truth ({exc})") from exc
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            r = json.loads(line)
            key = (format_time(parse_time(str(r["time"]))), str(r["crane"]))
            states[key] = (str(r["doing"]), r["holding"] is not None)
        except (ValueError, KeyError, TypeError) as exc:
            raise CarryDataError(f"{path}:{number}: not a crane truth record ({exc})") from exc
    return states


def extract_run(run_dir: Path) -> tuple[list[CarryCrop], list[StandRecord]]:
    """Every labelled crop of the run (module docstring), camera by camera in frame order, and
    its stands (``StandRecord``), from one reading of the run and its crane truth."""
    recording = read_run(run_dir)
    states = _crane_states(run_dir)
    crops = [
        crop
        for camera in recording.cameras
        for crop in _camera_crops(recording.name, camera, states)
    ]
    return crops, _stands(recording, states)


def _camera_crops(
    run: str, camera: CameraRecording, states: Mapping[tuple[str, str], tuple[str, bool]]
) -> Iterator[CarryCrop]:
    width, height = camera.frame_size()
    plans: list[tuple[int, CropRecord, tuple[float, float, float, float]]] = []
    parked_seen: dict[str, int] = {}
    for frame in camera.frames:
        time = format_time(frame.time)
        for annotation in frame.annotations:
            if annotation.kind != "crane":
                continue
            crane = annotation.object_id
            state = states.get((time, crane))
            if state is None or state[0] not in LABELLED_DOINGS:
                continue
            if visible_crane(frame, crane, width, height) is None:
                continue
            if state[0] == "parked":
                parked_seen[crane] = parked_seen.get(crane, 0) + 1
                if parked_seen[crane] % PARKED_EVERY:
                    continue
            record = CropRecord(run, camera.camera_id, crane, time, state[0], state[1])
            plans.append((frame.index, record, annotation.box_px))
    images = dict(camera.images({index for index, _, _ in plans}))
    for index, record, box in plans:
        rgb = np.asarray(cv2.cvtColor(images[index], cv2.COLOR_BGR2RGB), dtype=np.uint8)
        yield CarryCrop(record, crop(rgb, crop_window(box, STORED_SIDE_FACTOR), STORED_SIZE))


def _stands(
    recording: RunRecording, states: Mapping[tuple[str, str], tuple[str, bool]]
) -> list[StandRecord]:
    """The run's closed stationary intervals with the crane's load at their first and last
    second (a handling changes it within)."""
    stands = []
    for interval in recording.intervals:
        start, end = format_time(interval.start), format_time(interval.end)
        before, after = states.get((start, interval.crane)), states.get((end, interval.crane))
        if not interval.closed or before is None or after is None:
            continue
        stands.append(
            StandRecord(
                recording.name, interval.crane, start, end, interval.label, before[1], after[1]
            )
        )
    return stands


def write_shard(out_dir: Path, run: str, crops: list[CarryCrop], stands: list[StandRecord]) -> Path:
    """``<run>.npz`` and ``<run>.jsonl`` in ``out_dir`` (the shard written whole, then renamed)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    images = (
        np.stack([c.crop for c in crops])
        if crops
        else np.zeros((0, STORED_SIZE, STORED_SIZE, 3), np.uint8)
    )
    carrying = np.array([c.record.carrying for c in crops], dtype=np.uint8)
    shard = out_dir / f"{run}.npz"
    partial = out_dir / f"{run}.partial.npz"
    np.savez_compressed(partial, crops=images, carrying=carrying)
    partial.replace(shard)
    (out_dir / f"{run}.jsonl").write_text(
        "".join(json.dumps(asdict(c.record)) + "\n" for c in crops), encoding="utf-8"
    )
    (out_dir / f"{run}.stands.jsonl").write_text(
        "".join(json.dumps(asdict(s)) + "\n" for s in stands), encoding="utf-8"
    )
    return shard


def export_carry_dataset(
    runs: Mapping[str, Path],
    out_dir: Path,
    splits: Mapping[str, str],
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """One shard per run and ``dataset.json`` naming each run's split; returns the summary."""
    check_splits(runs, splits)
    counts: dict[str, dict[str, int]] = {}
    for name, path in runs.items():
        crops, stands = extract_run(path)
        write_shard(out_dir, name, crops, stands)
        laden = sum(c.record.carrying for c in crops)
        counts[name] = {"carrying": laden, "empty": len(crops) - laden}
        if progress is not None:
            progress(f"{name}: {len(crops)} crops, {laden} carrying")
    summary = {"format": "carry-crops", "runs": dict(splits), "crops": counts}
    (out_dir / "dataset.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return summary


@dataclass(frozen=True)
class CropSet:
    crops: NDArray[np.uint8]
    carrying: NDArray[np.uint8]
    records: tuple[CropRecord, ...]
    stands: tuple[StandRecord, ...] = ()

    def __len__(self) -> int:
        return len(self.records)


def read_crops(dataset: Path, split: str) -> CropSet:
    """All crops of the runs that ``dataset.json`` puts in ``split``."""
    manifest = dataset / "dataset.json"
    try:
        summary = json.loads(manifest.read_text(encoding="utf-8"))
        if summary.get("format") != "carry-crops":
            raise ValueError("its format is not carry-crops")
        runs = [name for name, side in summary["runs"].items() if side == split]
    except (OSError, ValueError, KeyError, AttributeError) as exc:
        raise CarryDataError(f"{manifest}: not a carry dataset ({exc})") from exc
    if not runs:
        raise CarryDataError(f"{manifest}: no run in split {split!r}")
    crops, carrying, records = [], [], []
    stands: list[StandRecord] = []
    for name in runs:
        shard = dataset / f"{name}.npz"
        try:
            with np.load(shard) as data:
                crops.append(data["crops"])
                carrying.append(data["carrying"])
            lines = (dataset / f"{name}.jsonl").read_text(encoding="utf-8").splitlines()
            shard_records = [CropRecord(**json.loads(x)) for x in lines if x.strip()]
            stand_path = dataset / f"{name}.stands.jsonl"
            if stand_path.is_file():
                stand_lines = stand_path.read_text(encoding="utf-8").splitlines()
                stands.extend(StandRecord(**json.loads(x)) for x in stand_lines if x.strip())
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise CarryDataError(f"{shard}: cannot read the shard ({exc})") from exc
        if len(shard_records) != len(carrying[-1]):
            raise CarryDataError(
                f"{shard}: {len(carrying[-1])} crops but {name}.jsonl lists {len(shard_records)}"
            )
        records.extend(shard_records)
    return CropSet(np.concatenate(crops), np.concatenate(carrying), tuple(records), tuple(stands))
