"""The carry classifier's data and commands on a real generated run (``training.carry_*``).

The 240 s ``demo`` run of ``demo_run_with_a_grasp`` (crane-1 takes WP1 up at 2 min 32 s and
carries it on) is cut into crane crops; each crop must carry the truth's load at its instant
and be of a crane with its hoist up, the stands must know the load before and after, the
shards must read back as written, and ``forgetrace train carry`` / ``carry-eval`` must train,
export, score and record on them. Accuracy is not checked here (a few steps on a few hundred
crops): the model card's command is.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from backend.cli.main import main
from training.carry_data import (
    LABELLED_DOINGS,
    CarryDataError,
    export_carry_dataset,
    read_crops,
)
from workers.clips import STORED_SIZE

RUN = "demo-grasp"


@pytest.fixture(scope="module")
def dataset(demo_run_with_a_grasp: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("carry")
    export_carry_dataset({RUN: demo_run_with_a_grasp}, out, {RUN: "train"})
    return out


def true_loads(run: Path) -> dict[tuple[str, str], tuple[str, bool]]:
    loads = {}
    for line in (run / "truth" / "cranes.jsonl").read_text().splitlines():
        r = json.loads(line)
        loads[(r["time"], r["crane"])] = (r["doing"], r["holding"] is not None)
    return loads


def test_each_crop_is_a_crane_with_its_hoist_up_labelled_with_what_it_held(
    dataset: Path, demo_run_with_a_grasp: Path
) -> None:
    crops = read_crops(dataset, "train")
    assert crops.crops.shape == (len(crops), STORED_SIZE, STORED_SIZE, 3)
    loads = true_loads(demo_run_with_a_grasp)
    for record, carrying in zip(crops.records, crops.carrying, strict=True):
        doing, holding = loads[(record.time, record.crane)]
        assert record.doing == doing
        assert doing in LABELLED_DOINGS
        assert bool(carrying) == record.carrying == holding
    assert 0 < int(crops.carrying.sum()) < len(crops)  # the grasp: both kinds
    # a crane with its tongs at the piece is not labelled
    assert not {"grasp", "release"} & {r.doing for r in crops.records}


def test_the_grasp_is_a_stand_its_crane_came_to_empty_and_left_carrying(dataset: Path) -> None:
    stands = read_crops(dataset, "train").stands
    grasps = [s for s in stands if s.label == "grasp"]
    assert grasps
    assert all(not s.carrying_before and s.carrying_after for s in grasps)
    assert all(s.carrying_before == s.carrying_after for s in stands if s.label == "none")


def test_a_missing_split_a_broken_shard_and_another_dataset_are_named(
    dataset: Path, tmp_path: Path
) -> None:
    with pytest.raises(CarryDataError, match="no run in split 'test'"):
        read_crops(dataset, "test")
    broken = tmp_path / "broken"
    shutil.copytree(dataset, broken)
    (broken / f"{RUN}.npz").write_bytes(b"not a shard")
    with pytest.raises(CarryDataError, match=rf"{RUN}\.npz: cannot read the shard"):
        read_crops(broken, "train")
    other = tmp_path / "other"
    other.mkdir()
    (other / "dataset.json").write_text(json.dumps({"runs": {RUN: "train"}}))
    with pytest.raises(CarryDataError, match="its format is not carry-crops"):
        read_crops(other, "train")


def three_splits(dataset: Path, out: Path) -> Path:
    """The same run under three names, one per split: the commands need all three."""
    out.mkdir()
    names = {RUN: "train", f"{RUN}-val": "val", f"{RUN}-test": "test"}
    for name in names:
        for suffix in (".npz", ".jsonl", ".stands.jsonl"):
            shutil.copy(dataset / f"{RUN}{suffix}", out / f"{name}{suffix}")
    (out / "dataset.json").write_text(json.dumps({"format": "carry-crops", "runs": names}))
    return out


def test_training_exports_a_model_scored_on_the_held_out_splits(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = three_splits(dataset, tmp_path / "data")
    model = tmp_path / "carry.onnx"
    argv = ["train", "carry", "--data", str(data), "--out", str(model)]
    assert main([*argv, "--steps", "3", "--batch", "8"]) == 0, capsys.readouterr().err
    assert "test accuracy" in capsys.readouterr().out
    record = json.loads(model.with_suffix(".training.json").read_text())
    assert record["config"]["steps"] == 3
    assert record["training_crops"] == len(read_crops(data, "train"))
    assert set(record["evaluation"]) == {"val", "test"}
    evaluate = ["train", "carry-eval", "--data", str(data), "--model", str(model)]
    assert main([*evaluate, "--json"]) == 0
    scores = json.loads(capsys.readouterr().out)
    assert scores == record["evaluation"]["test"]
    assert scores["crops"]["total"] == len(read_crops(data, "test"))
    assert scores["witness"]["asked"] == 2 * len(read_crops(data, "test").stands)
    assert main(evaluate) == 0
    assert "witness before/after stands" in capsys.readouterr().out


def test_bad_inputs_are_refused_naming_them(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = three_splits(dataset, tmp_path / "data")
    assert main(["train", "carry", "--data", str(data), "--out", str(tmp_path / "m.pt")]) == 2
    assert "must end in .onnx" in capsys.readouterr().err
    missing = tmp_path / "absent.onnx"
    assert main(["train", "carry-eval", "--data", str(data), "--model", str(missing)]) == 2
    assert f"{missing}: no such carry model" in capsys.readouterr().err
    assert main(["train", "carry-eval", "--data", str(tmp_path / "nowhere")]) == 2
    assert "not a carry dataset" in capsys.readouterr().err
    # a held-out test day among the training seeds, refused before anything is generated
    assert main(["train", "carry-data", "--out", str(tmp_path / "d"), "--seeds", "1001"]) == 2
    assert "held-out test days" in capsys.readouterr().err
    # without demo days too ("none" is a value, not a bad option: argparse would exit)
    no_demo = ["--seeds", "1001", "--demo-seeds", "none"]
    assert main(["train", "carry-data", "--out", str(tmp_path / "d"), *no_demo]) == 2
    assert "held-out test days" in capsys.readouterr().err
    assert main(["train", "carry-data", "--out", str(tmp_path / "d"), "--demo-seeds", "1001"]) == 2
    assert "held-out test days" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()
