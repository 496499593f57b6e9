"""The activity classifier's data and commands on a real generated run (``training.activity_*``).

The 90 s ``demo`` run of ``short_demo_run`` is cut into view clips; the clips must be what the
truth says (one per closed interval and camera that saw the crane, labelled as the interval,
the crane's keypoints inside the crop), the shards must read back as written, and
``forgetrace train activity`` / ``activity-eval`` must train, export, score and record on them.
Accuracy is not checked here (one epoch on a handful of clips): the model card's command is.
"""

from __future__ import annotations

import json
import shutil
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest

from backend.cli.main import main
from sim.recording import read_run
from training.activity_data import (
    LABELS,
    ActivityDataError,
    export_activity_dataset,
    read_clips,
    read_training_clips,
)
from training.activity_runs import ActivityDataRecipe, build_activity_dataset
from workers.clips import CLIP_FRAMES, MIN_VIEW_FRAMES, STORED_SIZE


@pytest.fixture(scope="module")
def dataset(short_demo_run: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("clips")
    export_activity_dataset({"demo-3": short_demo_run}, out, {"demo-3": "train"})
    return out


def test_each_clip_is_one_closed_interval_seen_by_one_camera(
    dataset: Path, short_demo_run: Path
) -> None:
    clips = read_clips(dataset, "train")
    assert len(clips) > 0
    assert clips.crops.shape == (len(clips), CLIP_FRAMES, STORED_SIZE, STORED_SIZE, 3)
    intervals = {
        (i.crane, i.start.isoformat()): i for i in read_run(short_demo_run).intervals if i.closed
    }
    seen = set()
    for record, label in zip(clips.records, clips.labels, strict=True):
        start = datetime.fromisoformat(record.start)
        interval = intervals[(record.crane, start.isoformat())]
        assert LABELS[int(label)] == record.label == interval.label
        assert record.frames_seen >= MIN_VIEW_FRAMES
        assert all(start <= datetime.fromisoformat(t) for t in record.times)
        seen.add((record.crane, record.start, record.camera))
    assert len(seen) == len(clips)  # no interval and camera twice


def test_the_visible_keypoints_lie_inside_their_crops(dataset: Path) -> None:
    clips = read_clips(dataset, "train")
    visible = clips.keypoints[..., 2] > 0
    xy = clips.keypoints[..., :2][visible]
    assert len(xy) > 0
    assert np.all((xy >= 0) & (xy <= STORED_SIZE))


def test_a_missing_split_and_a_broken_shard_are_named(dataset: Path, tmp_path: Path) -> None:
    with pytest.raises(ActivityDataError, match="no run in split 'test'"):
        read_clips(dataset, "test")
    broken = tmp_path / "broken"
    shutil.copytree(dataset, broken)
    (broken / "demo-3.npz").write_bytes(b"not a shard")
    with pytest.raises(ActivityDataError, match=r"demo-3\.npz: cannot read the shard"):
        read_clips(broken, "train")
    with pytest.raises(ActivityDataError, match="not an activity dataset"):
        read_clips(tmp_path / "nowhere", "train")


def three_splits(dataset: Path, out: Path) -> Path:
    """The same run under three names, one per split: the commands need all three."""
    out.mkdir()
    for name in ("demo-3", "demo-3-val", "demo-3-test"):
        for suffix in (".npz", ".jsonl"):
            shutil.copy(dataset / f"demo-3{suffix}", out / f"{name}{suffix}")
    splits = {"demo-3": "train", "demo-3-val": "val", "demo-3-test": "test"}
    (out / "dataset.json").write_text(json.dumps({"runs": splits, "labels": list(LABELS)}))
    return out


def test_training_exports_a_model_scored_on_the_held_out_splits(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = three_splits(dataset, tmp_path / "data")
    model = tmp_path / "activity.onnx"
    argv = ["train", "activity", "--data", str(data), "--out", str(model)]
    assert main([*argv, "--epochs", "1", "--batch", "4", "--variant", "kpga"]) == 0
    assert "test accuracy" in capsys.readouterr().out
    record = json.loads(model.with_suffix(".training.json").read_text())
    assert record["config"]["variant"] == "kpga"
    assert record["training_clips"] == len(read_clips(data, "train"))
    assert set(record["evaluation"]) == {"val", "test"}
    assert (
        main(["train", "activity-eval", "--data", str(data), "--model", str(model), "--json"]) == 0
    )
    scores = json.loads(capsys.readouterr().out)
    assert scores["view_clips"]["count"] == len(read_clips(data, "test"))
    assert scores == record["evaluation"]["test"]
    evaluate = ["train", "activity-eval", "--data", str(data), "--model", str(model), "--json"]
    assert main([*evaluate, "--symmetries", "mirror,reverse"]) == 0
    turned = json.loads(capsys.readouterr().out)
    assert turned["view_clips"]["count"] == scores["view_clips"]["count"]


def test_a_dataset_without_validation_runs_is_scored_on_its_test_runs(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = three_splits(dataset, tmp_path / "data")
    manifest = json.loads((data / "dataset.json").read_text())
    del manifest["runs"]["demo-3-val"]
    (data / "dataset.json").write_text(json.dumps(manifest))
    model = tmp_path / "activity.onnx"
    assert (
        main(["train", "activity", "--data", str(data), "--out", str(model), "--epochs", "1"]) == 0
    )
    capsys.readouterr()
    assert set(json.loads(model.with_suffix(".training.json").read_text())["evaluation"]) == {
        "test"
    }


def test_bad_options_are_refused_by_name(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = three_splits(dataset, tmp_path / "data")
    assert main(["train", "activity", "--data", str(data), "--out", str(tmp_path / "a.txt")]) == 2
    assert "must end in .onnx" in capsys.readouterr().err
    assert main(["train", "activity", "--data", str(data), "--ssim-weight", "-1"]) == 2
    assert "lambda must not be negative" in capsys.readouterr().err
    assert main(["train", "activity-eval", "--data", str(data), "--model", str(tmp_path)]) == 2
    assert str(tmp_path) in capsys.readouterr().err
    evaluate = ["train", "activity-eval", "--data", str(data), "--symmetries", "mirror,upside"]
    assert main(evaluate) == 2
    assert "--symmetries: symmetries 'mirror,upside'" in capsys.readouterr().err


def other_cut(dataset: Path, out: Path) -> Path:
    """A second dataset of the same day: its clips, and as many again cut another way (the
    same crops under other records, as another proposal rule's stands would be)."""
    out.mkdir()
    for suffix in (".npz", ".jsonl"):
        shutil.copy(dataset / f"demo-3{suffix}", out / f"demo-3{suffix}")
    shutil.copy(dataset / "demo-3.npz", out / "pipeline-demo-3.npz")
    records = [json.loads(line) for line in (dataset / "demo-3.jsonl").read_text().splitlines()]
    (out / "pipeline-demo-3.jsonl").write_text(
        "".join(json.dumps({**r, "source": "pipeline"}) + "\n" for r in records)
    )
    splits = {"demo-3": "train", "pipeline-demo-3": "train"}
    (out / "dataset.json").write_text(json.dumps({"runs": splits, "labels": list(LABELS)}))
    return out


def test_several_datasets_train_together_and_a_clip_in_two_counts_once(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = three_splits(dataset, tmp_path / "data")
    other = other_cut(dataset, tmp_path / "other")
    own = len(read_clips(data, "train"))
    union = read_training_clips([data, other])
    assert len(union) == 2 * own  # demo-3's clips once, the other cut's once
    assert sum(r.source == "pipeline" for r in union.records) == own
    assert union.crops.shape[0] == union.keypoints.shape[0] == len(union.labels) == 2 * own
    model = tmp_path / "activity.onnx"
    argv = ["train", "activity", "--data", str(data), "--also-train", str(other)]
    assert main([*argv, "--out", str(model), "--epochs", "1", "--batch", "4"]) == 0
    capsys.readouterr()
    record = json.loads(model.with_suffix(".training.json").read_text())
    assert record["training_clips"] == 2 * own
    assert record["also_trained_on"] == [str(other)]
    assert f"--also-train {other} " in record["command"]
    assert set(record["evaluation"]) == {"val", "test"}  # --data's held-out runs only


def test_a_missing_extra_dataset_is_named(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = three_splits(dataset, tmp_path / "data")
    nowhere = tmp_path / "nowhere"
    argv = ["train", "activity", "--data", str(data), "--also-train", str(nowhere)]
    assert main([*argv, "--out", str(tmp_path / "a.onnx")]) == 2
    assert f"{nowhere / 'dataset.json'}: not an activity dataset" in capsys.readouterr().err
    assert not (tmp_path / "a.onnx").exists()


def test_runs_generated_elsewhere_can_be_added_for_training_but_never_a_test_day(
    short_demo_run: Path, tmp_path: Path
) -> None:
    nothing_generated = ActivityDataRecipe(seeds=(), val_seeds=(), test_runs=())
    record = build_activity_dataset(
        nothing_generated, tmp_path / "out", extra_train=[short_demo_run], log=lambda _: None
    )
    assert record["runs"] == {"demo-3": "train"}
    assert record["folders"] == {"demo-3": str(short_demo_run)}
    assert len(read_clips(tmp_path / "out", "train")) > 0
    with pytest.raises(ValueError, match="not a generated run"):
        build_activity_dataset(nothing_generated, tmp_path / "x", extra_train=[tmp_path])
    as_test_day = ActivityDataRecipe(seeds=(), val_seeds=(), test_runs=(("demo", 3),))
    with pytest.raises(ValueError, match="demo-3 is a held-out test day"):
        build_activity_dataset(as_test_day, tmp_path / "y", extra_train=[short_demo_run])


def test_the_ablation_prints_table_5_s_rows_and_exports_each_model(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = three_splits(dataset, tmp_path / "data")
    figures, models = tmp_path / "ablation.json", tmp_path / "models"
    argv = ["train", "activity-ablation", "--data", str(data), "--epochs", "1", "--batch", "4"]
    assert main([*argv, "--json", str(figures), "--models", str(models)]) == 0
    printed = capsys.readouterr().out
    rows = ["plain", "NST-only", "KPGA lambda=0.1", "KPGA lambda=1", "KPGA lambda=5"]
    assert list(json.loads(figures.read_text())) == rows  # the paper's column order
    positions = [printed.index(f"\n{row} ") for row in rows]
    assert positions == sorted(positions)
    assert sorted(p.name for p in models.glob("*.onnx")) == [
        "activity-kpga-lambda-0.1.onnx",
        "activity-kpga-lambda-1.onnx",
        "activity-kpga-lambda-5.onnx",
        "activity-nst-only.onnx",
        "activity-plain.onnx",
    ]
