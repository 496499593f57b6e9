"""The carry witness (``workers.carrying``): what the cameras saw a crane carry, before and after.

Sightings are hand-made (time, camera, probability); the witness's verdicts must follow the
nearest ``window`` sighted steps on the asked side only, within the horizon, and only when sure.
The ONNX classifier is a freshly initialised ``training.carry_model.CarryNet`` exported by the
project's own exporter: its answers are checked for shape and range, and bad files and crops
for a clear error.
"""

from __future__ import annotations

from datetime import timedelta
from pathlib import Path

import numpy as np
import onnx
import pytest

from sim.examples import START
from training.carry_model import CarryNet
from training.carry_train import export_carry_onnx
from workers.carrying import (
    CarryModelError,
    CarryWitness,
    OnnxCarryClassifier,
    Sighting,
    implied_handling,
    verdict,
)
from workers.clips import CLIP_SIZE

CRANE = "crane-1"


def seen(k: float, p: float, camera: str = "c1") -> Sighting:
    return Sighting(START + timedelta(seconds=k), camera, p)


def witness_of(*sightings: Sighting, window: int = 3) -> CarryWitness:
    witness = CarryWitness(window=window)
    for s in sightings:
        witness.add(CRANE, s)
    return witness


def test_a_verdict_needs_the_mean_log_odds_sure_either_way() -> None:
    assert verdict([seen(0, 0.95), seen(1, 0.9)]) is True
    assert verdict([seen(0, 0.05), seen(1, 0.1)]) is False
    assert verdict([seen(0, 0.95), seen(1, 0.1)]) is None
    assert verdict([seen(0, 0.7)]) is None  # log-odds 0.85: not sure
    assert verdict([]) is None


def test_one_certain_sighting_cannot_outvote_several_sure_ones() -> None:
    sure = [seen(k, 0.99) for k in range(1, 5)]
    assert verdict([seen(0, 0.0), *sure]) is True
    assert verdict([seen(0, 1.0), *(seen(k, 0.01) for k in range(1, 5))]) is False


def test_before_reads_the_last_window_of_steps_before_the_instant_only() -> None:
    witness = witness_of(
        seen(0, 0.02), seen(1, 0.95), seen(2, 0.95), seen(3, 0.95), seen(10, 0.02), seen(11, 0.02)
    )
    assert witness.before(CRANE, START + timedelta(seconds=4)) is True
    # the step at 0 s is beyond the window of three steps; 10 s and 11 s are after the instant
    assert witness.before(CRANE, START + timedelta(seconds=3)) is None  # 0, 1, 2: mixed
    assert witness.after(CRANE, START + timedelta(seconds=3)) is None  # two steps after only
    assert witness.after(CRANE, START + timedelta(seconds=1)) is None  # 2, 3, 10: mixed


def test_after_waits_for_a_whole_window_of_sighted_steps() -> None:
    witness = witness_of(seen(0, 0.02), seen(5, 0.9), seen(6, 0.9))
    assert witness.after(CRANE, START) is None
    witness.add(CRANE, seen(7, 0.9))
    assert witness.after(CRANE, START) is True


def test_the_views_of_one_step_count_together_as_one_step() -> None:
    witness = witness_of(
        seen(0, 0.9, "c1"), seen(0, 0.9, "c3"), seen(1, 0.9, "c1"), seen(2, 0.3, "c3")
    )
    # three steps: four sightings, mean log-odds (2.2 + 2.2 + 2.2 - 0.85) / 4 = 1.44 < 2
    assert witness.before(CRANE, START + timedelta(seconds=3)) is None
    witness.add(CRANE, seen(3, 0.99, "c1"))
    witness.add(CRANE, seen(3, 0.99, "c2"))
    # steps 1, 2, 3: (2.2 - 0.85 + 3.9 + 3.9) / 4 = 2.3 (0.99 counts as 0.98)
    assert witness.before(CRANE, START + timedelta(seconds=4)) is True


def test_sightings_beyond_the_horizon_are_not_evidence() -> None:
    witness = CarryWitness(window=2, horizon_s=30.0)
    for k in (0, 1):
        witness.add(CRANE, seen(k, 0.95))
    assert witness.before(CRANE, START + timedelta(seconds=20)) is True
    assert witness.before(CRANE, START + timedelta(seconds=31)) is None
    assert witness.after(CRANE, START - timedelta(seconds=30.5)) is None  # 1 s is 31.5 s after
    assert witness.after(CRANE, START - timedelta(seconds=29)) is True


def test_each_crane_has_its_own_sightings_and_they_come_in_time_order() -> None:
    witness = witness_of(seen(0, 0.95), seen(1, 0.95), seen(2, 0.95))
    assert witness.before("crane-2", START + timedelta(seconds=3)) is None
    with pytest.raises(ValueError, match="before the latest one"):
        witness.add(CRANE, seen(1, 0.5))
    with pytest.raises(ValueError, match="at least one step"):
        CarryWitness(window=0)


@pytest.mark.parametrize(
    ("before", "after", "handling"),
    [
        (False, True, "grasp"),
        (True, False, "release"),
        (True, True, "none"),
        (False, False, "none"),
    ],
)
def test_the_loads_a_crane_came_and_left_with_say_what_its_stand_did(
    before: bool, after: bool, handling: str
) -> None:
    assert implied_handling(before, after) == handling


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("carry") / "carry.onnx"
    export_carry_onnx(CarryNet(), path)
    return path


def test_the_exported_classifier_gives_one_probability_per_crop(model: Path) -> None:
    rng = np.random.default_rng(0)
    crops = [rng.integers(0, 256, (CLIP_SIZE, CLIP_SIZE, 3), dtype=np.uint8) for _ in range(5)]
    p = OnnxCarryClassifier(model).probabilities(crops)
    assert p.shape == (5,)
    assert np.all((p >= 0) & (p <= 1))
    assert OnnxCarryClassifier(model).probabilities([]).shape == (0,)


def test_a_crop_of_another_size_is_refused_by_its_shape(model: Path) -> None:
    with pytest.raises(ValueError, match=r"crop 0: shape \(80, 80, 3\)"):
        OnnxCarryClassifier(model).probabilities([np.zeros((80, 80, 3), np.uint8)])


def test_a_missing_file_and_a_model_without_the_layout_are_named(
    model: Path, tmp_path: Path
) -> None:
    with pytest.raises(CarryModelError, match="no such carry model"):
        OnnxCarryClassifier(tmp_path / "none.onnx")
    bare = onnx.load(str(model))
    del bare.metadata_props[:]
    onnx.save(bare, str(tmp_path / "bare.onnx"))
    with pytest.raises(CarryModelError, match="no forgetrace_carry metadata"):
        OnnxCarryClassifier(tmp_path / "bare.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(CarryModelError, match="not a usable ONNX model"):
        OnnxCarryClassifier(tmp_path / "junk.onnx")
