"""Training datasets from generated runs: the YOLO pose export and the activity clips.

Two small runs of the demo scenario (``tests.sim_run``): ``day-a`` (five minutes, c1 drops out
for 8 s and c2 freezes for 10 s) and ``day-b`` (one minute, its last interval still open).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import yaml

from backend.domain.timestamps import parse_time
from sim.annotate import Annotation, BoxKind, Keypoint
from sim.datasets import (
    FLIP_IDX,
    KPT_SHAPE,
    ActivityClipSummary,
    DatasetError,
    RunSplit,
    YoloPoseSummary,
    export_activity_clips,
    export_yolo_pose,
    keypoint_heatmap,
    sample_positions,
    square_crop,
    to_crop,
    yolo_label_lines,
)
from sim.datasets_cli import add_export_arguments
from sim.effects import Realism
from sim.operations import Simulation
from sim.recording import RunRecording, read_run
from sim.render import Renderer
from tests.sim_run import build_run

DROPPED_S = (100.0, 108.0)
FROZEN_S = (150.0, 160.0)


@dataclass(frozen=True)
class Runs:
    a: Path
    b: Path
    simulation_a: Simulation


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Runs:
    root = tmp_path_factory.mktemp("runs")
    simulation = build_run(
        root / "day-a",
        seed=3,
        duration_s=300,
        dropouts={"c1": [DROPPED_S]},
        frozen={"c2": [FROZEN_S]},
    )
    build_run(root / "day-b", seed=4, duration_s=60)
    return Runs(root / "day-a", root / "day-b", simulation)


@pytest.fixture(scope="module")
def pose(runs: Runs, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, YoloPoseSummary]:
    out = tmp_path_factory.mktemp("pose")
    return out, export_yolo_pose([runs.a, runs.b], out, RunSplit(val_runs=("day-b",)))


@pytest.fixture(scope="module")
def clips(runs: Runs, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, ActivityClipSummary]:
    out = tmp_path_factory.mktemp("clips")
    return out, export_activity_clips([runs.a, runs.b], out, RunSplit(val_runs=("day-b",)))


def labels(out: Path) -> dict[str, list[list[float]]]:
    """Label file stem -> its lines as numbers."""
    return {
        p.stem: [[float(v) for v in line.split()] for line in p.read_text().splitlines()]
        for p in sorted((out / "labels").glob("*/*.txt"))
    }


def stem_parts(stem: str) -> tuple[str, str, int]:
    run, camera, frame = stem.rsplit("_", 2)
    return run, camera, int(frame)


# --- YOLO pose ---------------------------------------------------------------------------


def test_every_label_line_is_a_class_a_normalised_box_and_three_keypoints(
    pose: tuple[Path, YoloPoseSummary],
) -> None:
    out, summary = pose
    found = labels(out)
    lines = [line for rows in found.values() for line in rows]
    assert lines, "the export has no objects"
    for line in lines:
        assert len(line) == 5 + 3 * 3
        assert line[0] in (0, 1)
        coordinates = line[1:5] + line[5::3] + line[6::3]
        assert all(0.0 <= v <= 1.0 for v in coordinates)
        assert line[3] > 0
        assert line[4] > 0
        assert all(v in (0, 1, 2) for v in line[7::3])
    assert sum(1 for line in lines if line[0] == 0) == sum(
        s["crane"] for s in summary.objects.values()
    )
    doors = [line for line in lines if line[0] == 1]
    assert doors
    assert all(line[5:8] == [0, 0, 0] for line in doors), "door slot 0 is padding"


def test_a_box_contains_its_labelled_keypoints(pose: tuple[Path, YoloPoseSummary]) -> None:
    out, _ = pose
    tolerance = 1.0 / 480  # one pixel
    for rows in labels(out).values():
        for line in rows:
            cx, cy, w, h = line[1:5]
            for x, y, v in zip(line[5::3], line[6::3], line[7::3], strict=True):
                if v > 0:
                    assert cx - w / 2 - tolerance <= x <= cx + w / 2 + tolerance
                    assert cy - h / 2 - tolerance <= y <= cy + h / 2 + tolerance


def test_data_yaml_names_the_splits_classes_kpt_shape_and_flip_idx(
    pose: tuple[Path, YoloPoseSummary],
) -> None:
    out, _ = pose
    data = yaml.safe_load((out / "data.yaml").read_text())
    assert Path(data["path"]) == out.resolve()
    assert (out / data["train"]).is_dir()
    assert (out / data["val"]).is_dir()
    assert data["names"] == {0: "crane", 1: "furnace_door"}
    assert data["kpt_shape"] == list(KPT_SHAPE) == [3, 3]
    assert data["flip_idx"] == list(FLIP_IDX) == [0, 2, 1]
    assert data["keypoint_slots"]["furnace_door"] == ["padding", "left_edge", "right_edge"]


def test_images_and_labels_pair_up_and_each_run_lies_in_one_split(
    pose: tuple[Path, YoloPoseSummary],
) -> None:
    out, summary = pose
    images = {p.relative_to(out / "images").with_suffix("") for p in out.glob("images/*/*.jpg")}
    texts = {p.relative_to(out / "labels").with_suffix("") for p in out.glob("labels/*/*.txt")}
    assert images == texts
    splits_of: dict[str, set[str]] = {}
    for path in images:
        run, _, _ = stem_parts(path.name)
        splits_of.setdefault(run, set()).add(path.parts[0])
    assert splits_of == {"day-a": {"train"}, "day-b": {"val"}}
    assert summary.runs == {"day-a": "train", "day-b": "val"}
    assert summary.images["train"] + summary.images["val"] == len(images)


def test_dropped_and_frozen_frames_are_skipped(
    runs: Runs, pose: tuple[Path, YoloPoseSummary]
) -> None:
    out, summary = pose
    run = read_run(runs.a)
    exported = {stem_parts(p.stem)[1:] for p in out.glob("images/train/day-a_*.jpg")}
    for camera in run.cameras:
        ok = {f.index for f in camera.frames if f.status == "ok"}
        assert {k for c, k in exported if c == camera.camera_id} == ok
    status = {c.camera_id: [f.status for f in c.frames] for c in run.cameras}
    assert status["c1"].count("dropped") == 8
    assert status["c2"].count("frozen") == 10
    assert summary.skipped_frames == {"dropped": 8, "frozen": 10}


def test_dropped_frames_can_be_kept_as_backgrounds(runs: Runs, tmp_path: Path) -> None:
    summary = export_yolo_pose([runs.a], tmp_path, every_nth=4, include_dropped=True)
    dropped = [k for k in range(100, 108) if k % 4 == 0]
    for k in dropped:
        assert (tmp_path / "labels" / "train" / f"day-a_c1_{k:06d}.txt").read_text() == ""
    assert summary.backgrounds["train"] == len(dropped)
    assert summary.skipped_frames["dropped"] == 0


def test_a_label_drawn_back_lands_on_its_crane(
    runs: Runs, pose: tuple[Path, YoloPoseSummary]
) -> None:
    """Boxes equal the annotation file's; visible keypoints fall on pixels the crane covers (a
    clean render with and without that crane); the image is the video's frame; a crane the
    camera cannot see (all its keypoints in the frame hidden) has no label."""
    out, _ = pose
    simulation = runs.simulation_a
    scenario = simulation.scenario
    cameras = [c.pinhole() for c in scenario.camera_layout.cameras]
    renderer = Renderer(simulation.site, cameras, Realism.clean())
    run = read_run(runs.a)
    found = labels(out)
    frames = (40, 130, 200, 270)
    checked = 0
    for view, camera in zip(renderer.views, run.cameras, strict=True):
        decoded = dict(camera.images(frames))
        for index in frames:
            frame = camera.frames[index]
            stem = f"day-a_{camera.camera_id}_{index:06d}"
            rows = [r for r in found[stem] if r[0] == 0] if frame.status == "ok" else []
            cranes = [a for a in frame.annotations if a.kind == "crane" and not a.occluded]
            assert len(rows) == len(cranes)
            for row, annotation in zip(rows, cranes, strict=True):
                cx, cy, w, h = row[1:5]
                box = [
                    (cx - w / 2) * 640,
                    (cy - h / 2) * 480,
                    (cx + w / 2) * 640,
                    (cy + h / 2) * 480,
                ]
                assert box == pytest.approx(annotation.box_px, abs=0.01)
                snapshot = simulation.snapshots[index]
                alone = tuple(c for c in snapshot.cranes if c.crane_id != annotation.object_id)
                with_crane, _ = view.draw(snapshot)
                without, _ = view.draw(replace(snapshot, cranes=alone))
                mask = np.abs(with_crane.astype(int) - without.astype(int)).sum(axis=2) > 0
                assert mask.mean() < 0.2, "the crane alone covers a small part of the image"
                for x, y, v in zip(row[5::3], row[6::3], row[7::3], strict=True):
                    if v == 2:
                        col, line = round(x * 640), round(y * 480)
                        assert mask[line - 2 : line + 3, col - 2 : col + 3].any()
                        checked += 1
            if frame.status == "ok":
                image = cv2.imread(str(out / "images" / "train" / f"{stem}.jpg"))
                assert image is not None
                difference = np.abs(image.astype(int) - decoded[index].astype(int)).mean()
                assert difference < 3, "the image is the video's frame"
    assert checked >= 6


def test_yolo_lines_pad_doors_clip_boxes_and_drop_objects_outside() -> None:
    door = Annotation(
        "door", "door-1", (-20.0, 400.0, 100.0, 500.0),
        (Keypoint("left_edge", -20.0, 490.0, 0), Keypoint("right_edge", 100.0, 470.0, 2)),
    )  # fmt: skip
    crane = Annotation(
        "crane", "crane-1", (310.0, 100.0, 330.0, 160.0),
        (Keypoint("gripper_centre", 320.0, 110.0, 2), Keypoint("left_arm_tip", 312.0, 150.0, 1),
         Keypoint("right_arm_tip", 328.0, 150.0, 2)),
    )  # fmt: skip
    outside = Annotation("crane", "crane-2", (700.0, 10.0, 720.0, 40.0), ())
    lines = yolo_label_lines([door, crane, outside], 640, 480)
    assert len(lines) == 2
    d = [float(v) for v in lines[0].split()]
    assert d[:5] == pytest.approx([1, 50 / 640, 440 / 480, 100 / 640, 80 / 480], abs=1e-6)
    assert d[5:] == pytest.approx([0, 0, 0, 0, 0, 0, 100 / 640, 470 / 480, 2], abs=1e-6)
    c = [float(v) for v in lines[1].split()]
    assert c[5:] == pytest.approx(
        [320 / 640, 110 / 480, 2, 312 / 640, 150 / 480, 1, 328 / 640, 150 / 480, 2], abs=1e-6
    )


def test_yolo_lines_box_a_crane_by_what_the_image_shows_of_it_when_asked() -> None:
    tips = (Keypoint("gripper_centre", 320.0, 150.0, 2),)
    hidden_top = Annotation("crane", "crane-1", (310.0, 100.0, 330.0, 160.0), tips,
                            visible_box_px=(311.0, 130.0, 330.0, 160.0))  # fmt: skip
    unmeasured = Annotation("crane", "crane-2", (310.0, 100.0, 330.0, 160.0), tips)
    unseen = Annotation("crane", "crane-3", (310.0, 100.0, 330.0, 160.0), tips, None, True)

    def box(a: Annotation, boxes: BoxKind) -> list[float]:
        return [float(v) for v in yolo_label_lines([a], 640, 480, boxes)[0].split()[1:5]]

    whole = [320 / 640, 130 / 480, 20 / 640, 60 / 480]
    shown = [320.5 / 640, 145 / 480, 19 / 640, 30 / 480]
    assert box(hidden_top, "visible") == pytest.approx(shown, abs=1e-6)
    assert box(unmeasured, "visible") == pytest.approx(whole, abs=1e-6)
    assert yolo_label_lines([unseen], 640, 480, "visible") == []
    for a in (hidden_top, unmeasured, unseen):
        assert box(a, "projected") == pytest.approx(whole, abs=1e-6)


@pytest.mark.parametrize(
    ("split", "names", "expected"),
    [
        (RunSplit(val_runs=("b",)), ["a", "b", "c"], {"a": "train", "b": "val", "c": "train"}),
        (RunSplit(0.2), ["only"], {"only": "train"}),
        (RunSplit(0.0), ["a", "b"], {"a": "train", "b": "train"}),
    ],
)
def test_run_split(split: RunSplit, names: list[str], expected: dict[str, str]) -> None:
    assert split.assign(names) == expected


def test_a_fractional_split_is_stable_and_keeps_both_splits_filled() -> None:
    names = [f"day-{k}" for k in range(10)]
    assigned = RunSplit(0.3).assign(names)
    assert list(assigned.values()).count("val") == 3
    assert RunSplit(0.3).assign(list(reversed(names))) == assigned
    assert set(RunSplit(0.01).assign(names[:2]).values()) == {"train", "val"}
    with pytest.raises(DatasetError, match="nowhere"):
        RunSplit(val_runs=("nowhere",)).assign(names)


# --- activity clips ------------------------------------------------------------------------


def index(out: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in (out / "index.jsonl").read_text().splitlines()]


def intervals(run: RunRecording) -> dict[tuple[str, str], Any]:
    return {(i.crane, i.start.strftime("%Y%m%dT%H%M%S")): i for i in run.intervals}


def test_clips_have_their_shapes_dtypes_and_the_interval_label(
    runs: Runs, clips: tuple[Path, ActivityClipSummary]
) -> None:
    out, summary = clips
    lines = index(out)
    assert len(lines) == sum(sum(s.values()) for s in summary.clips.values())
    truth = {"day-a": intervals(read_run(runs.a)), "day-b": intervals(read_run(runs.b))}
    for line in lines:
        clip = np.load(out / line["path"])
        assert clip["frames"].shape == (16, 112, 112, 3)
        assert clip["frames"].dtype == np.uint8
        assert clip["heatmaps"].shape == (16, 112, 112)
        assert clip["heatmaps"].dtype == np.float32
        assert clip["keypoints"].shape == (16, 3, 3)
        interval = truth[line["run"]][(line["crane"], line["interval_id"].rsplit("_", 1)[1])]
        assert interval.closed
        assert ("grasp", "release", "none")[int(clip["label"])] == interval.label == line["label"]
        assert str(clip["camera"]) == line["camera"]
        assert str(clip["run"]) == line["run"]
        times = [parse_time(t) for t in clip["times"]]
        assert interval.start <= times[0]
        assert times[-1] <= interval.end
        assert times == sorted(times)
        assert clip["frames"].std() > 5, "a clip shows something"
    labels_seen = {line["label"] for line in lines}
    assert labels_seen == {"grasp", "release", "none"}


def test_heatmaps_peak_at_the_keypoints_in_crop_coordinates(
    runs: Runs, clips: tuple[Path, ActivityClipSummary]
) -> None:
    out, _ = clips
    recordings = {"day-a": read_run(runs.a), "day-b": read_run(runs.b)}
    checked = 0
    for line in index(out):
        clip = np.load(out / line["path"])
        camera = next(c for c in recordings[line["run"]].cameras if c.camera_id == line["camera"])
        x0, y0, x1, y1 = (int(v) for v in clip["crop_box_px"])
        assert x1 - x0 == y1 - y0
        assert x0 >= 0
        assert x1 <= 640
        assert y0 >= 0
        assert y1 <= 480
        for t, frame_index in enumerate(clip["frame_indices"]):
            crane = camera.frames[frame_index].crane(line["crane"])
            assert crane is not None
            heatmap = clip["heatmaps"][t]
            assert heatmap.max() == pytest.approx(1.0, abs=0.02)
            for k in crane.keypoints:
                x, y = to_crop(k.x_px, k.y_px, (x0, y0, x1 - x0), 112)
                col, row = round(x), round(y)
                if k.visibility > 0 and 0 <= col < 112 and 0 <= row < 112:
                    patch = heatmap[max(row - 1, 0) : row + 2, max(col - 1, 0) : col + 2]
                    assert patch.max() > 0.9
                    checked += 1
    assert checked > 100


def test_handling_index_is_the_sample_nearest_the_handling_instant(
    clips: tuple[Path, ActivityClipSummary],
) -> None:
    out, _ = clips
    for line in index(out):
        clip = np.load(out / line["path"])
        handling_index = int(clip["handling_index"])
        assert handling_index == line["handling_index"]
        if line["label"] == "none":
            assert handling_index == -1
            assert line["handling_time"] is None
            continue
        assert 0 <= handling_index < 16
        instant = parse_time(line["handling_time"])
        gaps = [abs((parse_time(t) - instant).total_seconds()) for t in clip["times"]]
        assert gaps[handling_index] == min(gaps)
        assert gaps[handling_index] <= line["duration_s"] / 15 + 1


def test_views_of_one_interval_share_its_id_and_hidden_views_are_left_out(
    runs: Runs, clips: tuple[Path, ActivityClipSummary]
) -> None:
    out, summary = clips
    lines = index(out)
    views: dict[str, list[str]] = {}
    for line in lines:
        views.setdefault(line["interval_id"], []).append(line["camera"])
    assert any(len(cameras) >= 2 for cameras in views.values())
    assert all(len(set(cameras)) == len(cameras) for cameras in views.values())
    # a camera that never saw the crane unhidden during an interval gives no clip of it
    run = read_run(runs.a)
    hidden = 0
    for interval in run.intervals:
        for camera in run.cameras:
            inside = [f for f in camera.frames if interval.start <= f.time <= interval.end]
            marks = [f.crane(interval.crane) for f in inside]
            if all(m is None or all(k.visibility < 2 for k in m.keypoints) for m in marks):
                hidden += 1
                interval_id = f"day-a_{interval.crane}_{interval.start:%Y%m%dT%H%M%S}"
                assert camera.camera_id not in views.get(interval_id, [])
    assert hidden > 0
    open_intervals = sum(not i.closed for r in (runs.a, runs.b) for i in read_run(r).intervals)
    assert summary.open_intervals == open_intervals > 0
    assert {line["split"] for line in lines if line["run"] == "day-b"} <= {"val"}
    assert {line["split"] for line in lines if line["run"] == "day-a"} == {"train"}


# --- helpers and the command line ---------------------------------------------------------


def test_crops_are_squares_inside_the_frame() -> None:
    assert square_crop((100, 100, 110, 140), 0.25, 640, 480) == (75, 90, 60)
    assert square_crop((0, 450, 10, 470), 0.25, 640, 480, min_side_px=32) == (0, 444, 32)
    assert square_crop((0, 0, 640, 480), 0.5, 640, 480) == (80, 0, 480)


def test_samples_cover_the_interval_end_to_end() -> None:
    assert sample_positions(46, 16)[0] == 0
    assert sample_positions(46, 16)[-1] == 45
    assert sample_positions(3, 5) == [0, 0, 1, 2, 2]


def test_heatmap_is_one_at_a_keypoint_and_empty_without() -> None:
    heatmap = keypoint_heatmap([(10.0, 20.0), (40.0, 5.0)], 64, 3.0)
    assert heatmap[20, 10] == pytest.approx(1.0)
    assert heatmap[5, 40] == pytest.approx(1.0)
    assert heatmap[50, 50] < 1e-6
    assert not keypoint_heatmap([], 64, 3.0).any()


def test_the_export_command_prints_the_summary_and_refuses_to_mix_datasets(
    runs: Runs, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    parser = argparse.ArgumentParser()
    add_export_arguments(parser)
    argv = [str(runs.a), "--format", "activity-clips", "--out", str(tmp_path), "--clip-frames", "8"]
    args = parser.parse_args(argv)
    assert args.handler(args) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["format"] == "activity-clips"
    assert printed["runs"] == {"day-a": "train"}
    assert np.load(next((tmp_path / "clips").glob("*.npz")))["frames"].shape[0] == 8
    assert args.handler(args) == 2
    assert "already holds a dataset" in capsys.readouterr().err
    args = parser.parse_args([*argv, "--overwrite"])
    assert args.handler(args) == 0


def test_a_folder_that_is_not_a_run_is_named(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="not a generated run"):
        export_yolo_pose([tmp_path / "nothing"], tmp_path / "out")
