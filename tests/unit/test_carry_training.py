"""The carry classifier's training side (``training.carry_*``): augmentation, training, scoring.

Crops are synthetic: a carried piece is a bright bar under the crane, an empty crane has none.
Training must learn that in a few dozen steps; the scoring must count crops per camera and day,
and the witness's verdicts around stands exactly as ``workers.carrying`` would give them.
"""

from __future__ import annotations

import random
from datetime import timedelta

import numpy as np
import pytest

from backend.domain.timestamps import format_time
from sim.examples import START
from training.carry_data import CropRecord, CropSet, StandRecord
from training.carry_model import CarryNet
from training.carry_train import CarryTrainConfig, augment_crop, predict, score, train_carry
from workers.clips import CLIP_SIZE, STORED_SIZE


def stored_crop(carrying: bool, rng: np.random.Generator) -> np.ndarray:
    image = rng.integers(40, 70, (STORED_SIZE, STORED_SIZE, 3), dtype=np.uint8)
    image[20:50, 38:42] = 20  # the tongs' rope
    if carrying:
        image[48:56, 28:52] = (250, 150, 60)  # a glowing piece
    return image


def crop_set(count: int, seed: int = 0) -> CropSet:
    rng = np.random.default_rng(seed)
    carrying = np.array([k % 2 for k in range(count)], dtype=np.uint8)
    records = tuple(
        CropRecord(
            "day", "c1", "crane-1", format_time(START + timedelta(seconds=k)), "travel", bool(c)
        )
        for k, c in enumerate(carrying)
    )
    return CropSet(np.stack([stored_crop(bool(c), rng) for c in carrying]), carrying, records)


def test_an_augmented_crop_is_the_classifiers_size_and_varies() -> None:
    image = stored_crop(True, np.random.default_rng(0))
    rng = random.Random(0)
    first, second = augment_crop(image, rng), augment_crop(image, rng)
    assert first.shape == (CLIP_SIZE, CLIP_SIZE, 3)
    assert first.dtype == np.uint8
    assert not np.array_equal(first, second)


def test_a_few_dozen_steps_learn_to_see_a_piece_in_the_tongs() -> None:
    train = crop_set(64)
    net = train_carry(
        train, CarryTrainConfig(steps=60, batch=16, warmup_steps=5), log=lambda _: None
    )
    held_out = crop_set(40, seed=1)
    p = predict(net, held_out)
    assert ((p >= 0.5) == held_out.carrying.astype(bool)).mean() >= 0.95


def test_training_needs_both_kinds_of_crop() -> None:
    only_empty = crop_set(4)
    only_empty = CropSet(only_empty.crops, np.zeros(4, np.uint8), only_empty.records)
    with pytest.raises(ValueError, match="carrying and empty crops"):
        train_carry(only_empty, CarryTrainConfig(steps=1))


def test_scoring_counts_crops_and_asks_the_witness_about_each_stand() -> None:
    # crane-1 seen 0-9 s empty and 20-29 s carrying: a grasp stood over 10-19 s
    times = [*range(0, 10), *range(20, 30)]
    records = tuple(
        CropRecord(
            "day", "c2", "crane-1", format_time(START + timedelta(seconds=k)), "travel", k >= 20
        )
        for k in times
    )
    truth = np.array([r.carrying for r in records], dtype=np.uint8)
    probabilities = np.where(truth == 1, 0.95, 0.05)
    probabilities[0] = 0.9  # one wrong crop, far from the stand
    stand = StandRecord(
        "day",
        "crane-1",
        format_time(START + timedelta(seconds=10)),
        format_time(START + timedelta(seconds=19)),
        "grasp",
        False,
        True,
    )
    unseen = StandRecord("day", "crane-2", stand.start, stand.end, "none", False, False)
    crops = CropSet(np.zeros((len(records), 1, 1, 3), np.uint8), truth, records, (stand, unseen))
    figures = score(probabilities, crops).to_json()
    assert figures["crops"] == {"right": 19, "total": 20, "accuracy": 0.95}
    assert figures["by_camera"]["c2"]["total"] == 20
    assert figures["by_run"]["day"]["right"] == 19
    assert figures["witness"]["asked"] == 4
    assert figures["witness"]["right"] == figures["witness"]["total"] == 2
    assert figures["handling_by_load_change"] == {
        "grasp": {"right": 1, "total": 1, "accuracy": 1.0}
    }


def test_an_untrained_network_still_answers_every_crop() -> None:
    p = predict(CarryNet(), crop_set(3))
    assert p.shape == (3,)
    assert np.all((p >= 0) & (p <= 1))
