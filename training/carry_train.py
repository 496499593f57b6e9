"""Training ``training.carry_model.CarryNet`` on carry crops, its evaluation and ONNX export.

``train_carry(crops, config)`` runs ``config.steps`` AdamW steps (a linear warm-up, then a
cosine decay) on batches drawn with equal weight for carrying and empty crops. Augmentation
(``augment_crop``): a random square window of the stored crop (``min_window`` to 100 % of its
side, anywhere inside it) resampled to the classifier's size, so the network does not learn the
exact framing of the true boxes; a horizontal flip; gain, offset, tint and gamma, so it does not
learn one day's light; and sensor noise.

``evaluate_onnx(model, crops)`` scores the exported file on the centre window (what inference
cuts) per crop, overall and
per camera, and then what the pipeline asks of it: for every closed stationary interval of the
truth (``training.carry_data.StandRecord``), the ``workers.carrying.CarryWitness`` verdict of
the crops before it began and after it ended against what the crane held then, and the
handling those two verdicts imply (empty then carrying: a grasp) against the interval's label.
"""

from __future__ import annotations

import random
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from numpy.typing import NDArray
from torch.nn import functional

from backend.domain.timestamps import parse_time
from training.activity_train import random_window
from training.carry_data import CropSet
from training.carry_model import CarryNet, CarryNetConfig, ExportedCarryNet
from training.onnx_export import warmup_cosine, write_onnx
from workers.carrying import CarryWitness, OnnxCarryClassifier, Sighting, implied_handling
from workers.clips import CLIP_SIZE, SIDE_FACTOR, centre_window


@dataclass(frozen=True)
class CarryTrainConfig:
    steps: int = 3000
    batch: int = 64
    learning_rate: float = 2e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 50
    seed: int = 0
    min_window: float = 0.7
    """The smallest random window, as a share of the stored crop's side."""


def augment_crop(
    image: NDArray[np.uint8], rng: random.Random, size: int = CLIP_SIZE, min_window: float = 0.7
) -> NDArray[np.uint8]:
    """One augmented (size, size, 3) crop of a stored one (module docstring)."""
    matrix, _, _, _ = random_window(image.shape[0], size, rng, min_window)
    warped: NDArray[np.float64] = np.asarray(
        cv2.warpAffine(image, matrix, (size, size), flags=cv2.INTER_LINEAR), dtype=np.float64
    )
    if rng.random() < 0.5:
        warped = warped[:, ::-1]
    gamma = rng.uniform(0.8, 1.25)
    warped = 255.0 * (warped / 255.0) ** gamma
    tint = np.array([rng.uniform(0.93, 1.07) for _ in range(3)])
    warped = warped * rng.uniform(0.75, 1.25) * tint + rng.uniform(-15.0, 15.0)
    sigma = rng.uniform(0.0, 4.0)
    if sigma > 0.5:
        noise = np.random.default_rng(rng.getrandbits(32)).normal(0.0, sigma, warped.shape)
        warped = warped + noise
    out: NDArray[np.uint8] = np.clip(warped, 0, 255).astype(np.uint8)
    return out


def _tensor(images: Sequence[NDArray[np.uint8]]) -> torch.Tensor:
    batch = np.ascontiguousarray(np.stack(list(images))).astype(np.float32) / 255.0
    return torch.from_numpy(batch).permute(0, 3, 1, 2)


def train_carry(
    train: CropSet,
    config: CarryTrainConfig,
    *,
    net_config: CarryNetConfig | None = None,
    log: Callable[[str], None] = print,
) -> CarryNet:
    classes = [np.flatnonzero(train.carrying == c).tolist() for c in (0, 1)]
    if not all(classes):
        raise ValueError("training needs carrying and empty crops, got only one kind")
    torch.manual_seed(config.seed)
    rng = random.Random(config.seed)
    net = CarryNet(net_config)
    optimizer = torch.optim.AdamW(
        net.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay
    )
    net.train()
    began = time.perf_counter()
    running = 0.0
    for step in range(config.steps):
        chosen = [rng.choice(classes[k % 2]) for k in range(config.batch)]
        images = [augment_crop(train.crops[k], rng, min_window=config.min_window) for k in chosen]
        labels = torch.tensor([float(train.carrying[k]) for k in chosen])
        for group in optimizer.param_groups:
            group["lr"] = warmup_cosine(
                step, config.steps, config.learning_rate, config.warmup_steps, 0.02
            )
        loss = functional.binary_cross_entropy_with_logits(net(_tensor(images)), labels)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()  # type: ignore[no-untyped-call]
        optimizer.step()
        running += float(loss.detach())
        if (step + 1) % 250 == 0 or step + 1 == config.steps:
            shown = running / ((step % 250) + 1)
            log(
                f"step {step + 1}/{config.steps} loss {shown:.4f} "
                f"({time.perf_counter() - began:.0f} s)"
            )
            running = 0.0
    return net.eval()


@torch.no_grad()
def predict(net: CarryNet, crops: CropSet, batch: int = 256) -> NDArray[np.float64]:
    """The probability of carrying of every crop's centre window."""
    net.eval()
    out = []
    for first in range(0, len(crops), batch):
        window = centre_window(crops.crops[first : first + batch])
        out.append(torch.sigmoid(net(_tensor(list(window)))).numpy())
    return np.concatenate(out).astype(np.float64) if out else np.zeros(0)


@dataclass
class Tally:
    right: int = 0
    total: int = 0

    def add(self, correct: bool) -> None:
        self.right += int(correct)
        self.total += 1

    def to_json(self) -> dict[str, Any]:
        share = self.right / self.total if self.total else None
        return {"right": self.right, "total": self.total, "accuracy": share}


@dataclass
class CarryEvaluation:
    crops: Tally = field(default_factory=Tally)
    by_camera: dict[str, Tally] = field(default_factory=lambda: defaultdict(Tally))
    by_run: dict[str, Tally] = field(default_factory=lambda: defaultdict(Tally))
    verdicts: Tally = field(default_factory=Tally)
    """Before and after verdicts given, right or wrong."""
    asked: int = 0
    """Before and after verdicts asked for (two per stand)."""
    handlings: dict[str, Tally] = field(default_factory=lambda: defaultdict(Tally))
    """Per true label, stands with both verdicts: the implied handling right or wrong."""

    def to_json(self) -> dict[str, Any]:
        covered = self.verdicts.total / self.asked if self.asked else None
        return {
            "crops": self.crops.to_json(),
            "by_camera": {k: v.to_json() for k, v in sorted(self.by_camera.items())},
            "by_run": {k: v.to_json() for k, v in sorted(self.by_run.items())},
            "witness": {**self.verdicts.to_json(), "asked": self.asked, "given_share": covered},
            "handling_by_load_change": {k: v.to_json() for k, v in sorted(self.handlings.items())},
        }


def score(probabilities: NDArray[np.float64], crops: CropSet) -> CarryEvaluation:
    result = CarryEvaluation()
    sightings: dict[tuple[str, str], list[Sighting]] = defaultdict(list)
    for record, p in zip(crops.records, probabilities, strict=True):
        right = (p >= 0.5) == record.carrying
        result.crops.add(bool(right))
        result.by_camera[record.camera].add(bool(right))
        result.by_run[record.run].add(bool(right))
        sightings[(record.run, record.crane)].append(
            Sighting(parse_time(record.time), record.camera, float(p))
        )
    witnesses: dict[tuple[str, str], CarryWitness] = {}
    for key, seen in sightings.items():
        fresh = CarryWitness()  # the pipeline's settings
        for s in sorted(seen, key=lambda s: s.time):
            fresh.add(key[1], s)
        witnesses[key] = fresh
    for stand in crops.stands:
        found = witnesses.get((stand.run, stand.crane))
        result.asked += 2
        if found is None:
            continue
        before = found.before(stand.crane, parse_time(stand.start))
        after = found.after(stand.crane, parse_time(stand.end))
        for said, truth in ((before, stand.carrying_before), (after, stand.carrying_after)):
            if said is not None:
                result.verdicts.add(said == truth)
        if before is not None and after is not None:
            result.handlings[stand.label].add(implied_handling(before, after) == stand.label)
    return result


def evaluate_onnx(model: Path, crops: CropSet, batch: int = 256) -> CarryEvaluation:
    """``score`` of the ONNX file itself on the crops' centre windows, as the pipeline runs it."""
    classifier = OnnxCarryClassifier(model)
    probabilities = [
        classifier.probabilities(list(centre_window(crops.crops[first : first + batch])))
        for first in range(0, len(crops), batch)
    ]
    return score(np.concatenate([np.zeros(0), *probabilities]), crops)


def export_carry_onnx(net: CarryNet, path: Path) -> None:
    """Write ``ExportedCarryNet`` (opset 17, dynamic batch) with its input layout as metadata."""
    size = net.config.size
    layout = {"size": size, "side_factor": SIDE_FACTOR, "config": asdict(net.config)}
    write_onnx(
        ExportedCarryNet(net.eval()),
        torch.zeros(1, 3, size, size),
        path,
        "crops",
        ("carrying",),
        {"forgetrace_carry": layout},
    )
