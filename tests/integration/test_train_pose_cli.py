"""``forgetrace train pose`` end to end: a YOLO-pose dataset in, an ONNX model workers.pose reads.

The dataset is written by hand (generating twin days is far too slow for a test): four training
and two validation frames of 640 x 480, each with a crane and a door drawn as rectangles and
labelled in ``sim.datasets``' YOLO-pose layout (normalised ``class cx cy w h`` then three
keypoints ``x y v``; the door's slot 0 is ``0 0 0``). Training is two steps of two 64 px crops:
what is tested is the command's contract (the model file, its layout metadata, the training
record, resuming from the work folder, the checks on its options), not what the model learns.
"""

from __future__ import annotations

import contextlib
import io
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort
import pytest
import torch

from backend.cli.main import main
from training.pose_model import ExportedPoseNet
from training.pose_train import TrainConfig, load_average, train_pose
from workers.detections import Detections
from workers.pose import ForgetracePoseLayout, OnnxPoseEstimator, PoseEstimatorConfig

WIDTH, HEIGHT = 640, 480


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread() -> Iterator[None]:
    """Steps of two 64 px crops are milliseconds on one thread; on a busy machine torch's
    thread pool can make them seconds."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def write_frame(dataset: Path, split: str, name: str, shift: int) -> None:
    image = np.full((HEIGHT, WIDTH, 3), 90, dtype=np.uint8)
    crane = (200 + shift, 100, 280 + shift, 180)  # x0, y0, x1, y1
    door = (420, 260 - shift, 520, 400 - shift)
    cv2.rectangle(image, crane[:2], crane[2:], (230, 200, 40), thickness=-1)
    cv2.rectangle(image, door[:2], door[2:], (40, 40, 220), thickness=-1)
    (dataset / "images" / split).mkdir(parents=True, exist_ok=True)
    (dataset / "labels" / split).mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(dataset / "images" / split / f"{name}.jpg"), image)

    def box(x0: int, y0: int, x1: int, y1: int) -> list[float]:
        return [
            (x0 + x1) / 2 / WIDTH,
            (y0 + y1) / 2 / HEIGHT,
            (x1 - x0) / WIDTH,
            (y1 - y0) / HEIGHT,
        ]

    def point(x: float, y: float, v: int) -> list[float]:
        return [x / WIDTH, y / HEIGHT, v]

    cx = (crane[0] + crane[2]) / 2
    crane_line = [0, *box(*crane), *point(cx, crane[3], 2)]
    crane_line += [*point(crane[0], crane[1], 2), *point(crane[2], crane[1], 1)]
    door_line = [1, *box(*door), 0, 0, 0, *point(door[0], door[3], 2)]
    door_line += point(door[2], door[3], 2)
    text = "\n".join(" ".join(f"{v:g}" for v in line) for line in (crane_line, door_line))
    (dataset / "labels" / split / f"{name}.txt").write_text(text + "\n", encoding="utf-8")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("dataset")
    for k in range(4):
        write_frame(root, "train", f"day_c1_{k:04d}", shift=12 * k)
    for k in range(2):
        write_frame(root, "val", f"eval_c1_{k:04d}", shift=6 + 12 * k)
    return root


def train(
    data: Path, out: Path, work: Path, *, steps: int = 2, batch: int = 2, crop: int = 64
) -> int:
    """``forgetrace train pose`` with these options; its exit code."""
    options: dict[str, Path | int] = {"--data": data, "--out": out, "--work": work}
    options |= {"--steps": steps, "--batch": batch, "--crop": crop}
    return main(["train", "pose", *(str(v) for option in options.items() for v in option)])


@dataclass(frozen=True)
class Trained:
    model: Path
    work: Path
    stdout: str
    stderr: str


@pytest.fixture(scope="module")
def trained(dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Trained:
    """One training run, shared by the tests that read what it wrote (capsys is per test)."""
    root = tmp_path_factory.mktemp("trained")
    model, work = root / "pose.onnx", root / "work"
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = train(dataset, model, work)
    assert code == 0, stderr.getvalue()
    return Trained(model, work, stdout.getvalue(), stderr.getvalue())


def frame() -> np.ndarray:
    image = np.full((HEIGHT, WIDTH, 3), 90, dtype=np.uint8)
    cv2.rectangle(image, (200, 100), (280, 180), (230, 200, 40), thickness=-1)
    return image


def test_the_command_trains_the_steps_asked_for_and_says_what_it_wrote(trained: Trained) -> None:
    assert "step 2/2" in trained.stderr
    assert "resuming" not in trained.stderr
    assert f"wrote {trained.model}" in trained.stdout
    assert "(2 steps" in trained.stdout
    assert (trained.work / "checkpoint.pt").is_file()


def test_the_command_writes_an_onnx_model_workers_pose_loads_by_its_path_alone(
    trained: Trained,
) -> None:
    assert trained.model.is_file()
    estimator = OnnxPoseEstimator(PoseEstimatorConfig(path=trained.model))
    assert isinstance(estimator.layout, ForgetracePoseLayout)
    assert estimator.layout.stride == 8
    assert estimator.layout.class_count == 2
    assert estimator.layout.keypoints_per_object == 3
    assert estimator.input_shape == (HEIGHT, WIDTH)
    assert estimator.dynamic_batch
    assert estimator.class_keypoints == {0: (0, 1, 2), 1: (1, 2)}

    detections = estimator.detect(frame())
    assert isinstance(detections, Detections)
    assert detections.keypoints.shape[1:] == (3, 3)
    both = estimator.detect_batch([frame(), frame()[::-1].copy()])
    assert len(both) == 2


def test_the_onnx_file_computes_what_the_checkpoint_s_average_computes(trained: Trained) -> None:
    images = np.random.default_rng(5).random((1, 3, HEIGHT, WIDTH), dtype=np.float32)
    session = ort.InferenceSession(str(trained.model), providers=["CPUExecutionProvider"])
    (from_onnx,) = session.run(None, {"images": images})
    exported = ExportedPoseNet(load_average(trained.work / "checkpoint.pt"), HEIGHT, WIDTH).eval()
    with torch.no_grad():
        from_torch = exported(torch.from_numpy(images)).numpy()
    assert from_onnx.shape == (1, 4 + 2 + 9, (HEIGHT // 8) * (WIDTH // 8))
    scores = slice(4, 4 + 2)
    boxes_and_keypoints = np.r_[0:4, 6:15]
    np.testing.assert_allclose(
        from_onnx[:, boxes_and_keypoints], from_torch[:, boxes_and_keypoints], rtol=1e-4, atol=1e-3
    )
    # the 3 x 3 peak test may break the near-ties of an untrained net's flat ~0.01 scores
    # either way: where both kept a cell they agree, and they keep nearly the same cells
    onnx_scores, torch_scores = from_onnx[:, scores], from_torch[:, scores]
    both = (onnx_scores > 0) & (torch_scores > 0)
    np.testing.assert_allclose(onnx_scores[both], torch_scores[both], rtol=1e-4, atol=1e-5)
    assert ((onnx_scores > 0) != (torch_scores > 0)).mean() < 0.01


def test_the_training_record_names_the_command_that_was_run(trained: Trained) -> None:
    record = json.loads(trained.model.with_suffix(".training.json").read_text(encoding="utf-8"))
    assert record["command"].startswith("forgetrace train pose --data ")


def test_the_training_record_beside_the_model_holds_the_steps_and_configuration(
    trained: Trained, dataset: Path
) -> None:
    record = json.loads(trained.model.with_suffix(".training.json").read_text(encoding="utf-8"))
    assert record["model"] == "pose.onnx"
    assert record["steps"] == 2
    assert record["dataset"] == str(dataset)
    assert record["config"]["steps"] == 2
    assert record["config"]["batch"] == 2
    assert record["config"]["crop"] == 64
    assert (record["config"]["input_height"], record["config"]["input_width"]) == (HEIGHT, WIDTH)
    assert set(record["final_losses"]) >= {"total", "focal", "box", "iou", "keypoints"}
    assert all(np.isfinite(v) for v in record["final_losses"].values())


def test_a_second_run_in_the_same_work_folder_resumes_rather_than_retrains(
    trained: Trained, dataset: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    checkpoint = trained.work / "checkpoint.pt"
    before = checkpoint.read_bytes()
    again = trained.model.with_name("again.onnx")
    assert train(dataset, again, trained.work) == 0
    out, err = capsys.readouterr()
    assert f"resuming at step 2 from {checkpoint}" in err
    assert "step 1/" not in err
    assert "step 2/2" not in err  # no step was taken, so none was reported
    assert "(2 steps" in out
    assert checkpoint.read_bytes() == before
    record = json.loads(again.with_suffix(".training.json").read_text(encoding="utf-8"))
    assert record["steps"] == 2
    first_record = json.loads(trained.model.with_suffix(".training.json").read_text("utf-8"))
    assert record["final_losses"] == first_record["final_losses"], "the losses are kept"
    # the same weights: the two files compute the same thing
    session = ort.InferenceSession(str(again), providers=["CPUExecutionProvider"])
    first = ort.InferenceSession(str(trained.model), providers=["CPUExecutionProvider"])
    images = np.random.default_rng(6).random((1, 3, HEIGHT, WIDTH), dtype=np.float32)
    np.testing.assert_array_equal(
        session.run(None, {"images": images})[0], first.run(None, {"images": images})[0]
    )


@pytest.mark.parametrize(("steps", "batch"), [(3, 2), (2, 3)])
def test_another_configuration_in_the_same_work_folder_is_refused(
    trained: Trained,
    dataset: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    steps: int,
    batch: int,
) -> None:
    checkpoint = trained.work / "checkpoint.pt"
    before = checkpoint.read_bytes()
    out = tmp_path / "other.onnx"
    assert train(dataset, out, trained.work, steps=steps, batch=batch) == 2
    err = capsys.readouterr().err
    assert f"{checkpoint} was written with another training configuration" in err
    assert "fresh work folder" in err
    assert not out.exists()
    assert checkpoint.read_bytes() == before


def test_a_model_file_not_ending_in_onnx_is_refused(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert train(dataset, tmp_path / "x.txt", tmp_path / "work") == 2
    err = capsys.readouterr().err
    assert "--out" in err
    assert "x.txt" in err
    assert ".onnx" in err
    assert not (tmp_path / "work").exists()
    assert not (tmp_path / "x.txt").exists()


def test_a_crop_not_a_multiple_of_32_is_refused(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert train(dataset, tmp_path / "pose.onnx", tmp_path / "work", crop=50) == 2
    err = capsys.readouterr().err
    assert "--crop 50" in err
    assert "multiple of 32" in err
    assert not (tmp_path / "work").exists()


def test_a_folder_that_is_not_a_dataset_is_named(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert train(tmp_path / "nothing", tmp_path / "pose.onnx", tmp_path / "work") == 2
    err = capsys.readouterr().err
    assert str(tmp_path / "nothing" / "images" / "train") in err
    assert not (tmp_path / "pose.onnx").exists()


class Interrupted(Exception):
    pass


def test_an_interrupted_run_resumed_ends_where_an_uninterrupted_one_does(
    dataset: Path, tmp_path: Path
) -> None:
    config = TrainConfig(steps=2, batch=2, crop=64, checkpoint_every=1)
    whole = train_pose(dataset, tmp_path / "whole", config, log=lambda _: None)
    assert whole.steps == 2

    def stop_after_step_1(message: str) -> None:
        if message.startswith("step 1/2"):
            raise Interrupted

    with pytest.raises(Interrupted):
        train_pose(dataset, tmp_path / "parts", config, log=stop_after_step_1)
    said: list[str] = []
    resumed = train_pose(dataset, tmp_path / "parts", config, log=said.append)
    assert said[0].startswith("resuming at step 1 from ")
    assert [m.split(" ")[1] for m in said[1:]] == ["2/2"]
    assert resumed.steps == 2
    for name in ("net", "average"):
        first = torch.load(whole.checkpoint, weights_only=False)[name]
        second = torch.load(resumed.checkpoint, weights_only=False)[name]
        assert first.keys() == second.keys()
        for key in first:
            torch.testing.assert_close(second[key], first[key], msg=f"{name} {key}")
