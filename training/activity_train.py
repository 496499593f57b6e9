"""Training ``training.activity_model.ActivityNet`` on view clips, its evaluation and ONNX export.

``train_activity(dataset, config)`` runs ``config.epochs`` passes over the training clips in
batches drawn with equal weight per class (the twin has twice as many none intervals as
grasps), AdamW with a linear warm-up and a cosine decay, and returns the trained network. The
loss is eq. 11: cross entropy plus ``config.ssim_weight`` (lambda) times the SSIM loss between
the spatial attention A_S and the keypoint heat map, for the ``kpga`` variant only.

Augmentation (``augment_clip``), the same for every frame of a clip so motion stays motion: a
random square window of the stored crop (70 to 100 % of its side, anywhere inside it) resampled
to the classifier's size, so the network does not learn the exact framing of the true boxes it is
trained on; a horizontal flip; and per frame a small colour jitter (the paper's), gain, offset
and tint. Then, with probability ``reverse_time``, the clip is played backwards
(``reverse_clip``): a grasp backwards is a release (the loaded tongs come down, open and go up
empty) and a release backwards a grasp, while a none stays a none. The two differ mostly in the
order of what happens, and the first model trained without this called a third of the held-out
grasps releases: the network had learnt what a handling looks like, not which way it went.

``evaluate(net, clips)`` scores the centre window (what inference cuts): accuracy per view clip
and per interval, fusing an interval's views by the mean of their class probabilities
(``fuse_views``), per class and overall.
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
from torch import Tensor, nn
from torch.nn import functional

from training.activity_data import LABELS, ClipRecord, ClipSet
from training.activity_model import (
    ActivityNet,
    ActivityNetConfig,
    ExportedActivityNet,
    Variant,
    heatmap_at,
    ssim_loss,
)
from training.onnx_export import warmup_cosine, write_onnx
from workers.clips import CLIP_SIZE, centre_window, keypoint_heatmap


@dataclass(frozen=True)
class ActivityTrainConfig:
    variant: Variant = "kpga"
    ssim_weight: float = 1.0
    """Lambda of eq. 11 (kpga only)."""
    epochs: int = 12
    batch: int = 16
    learning_rate: float = 2e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 30
    seed: int = 0
    min_window: float = 0.7
    """The smallest random window, as a share of the stored crop's side."""
    reverse_time: float = 0.5
    """How often a clip is played backwards, a grasp then labelled a release and vice versa."""


def random_window(
    stored: int, size: int, rng: random.Random, min_window: float
) -> tuple[NDArray[np.float64], float, float, float]:
    """A random square window of a stored crop (``min_window`` to all of its side, anywhere
    inside it) resampled to ``size``: the affine matrix for ``cv2.warpAffine``, the window's
    corner (x0, y0) and its scale."""
    side = stored * rng.uniform(min_window, 1.0)
    x0 = rng.uniform(0.0, stored - side)
    y0 = rng.uniform(0.0, stored - side)
    scale = size / side
    matrix = np.array([[scale, 0.0, -x0 * scale], [0.0, scale, -y0 * scale]])
    return matrix, x0, y0, scale


def augment_clip(
    crops: NDArray[np.uint8],
    keypoints: NDArray[np.float32],
    rng: random.Random,
    size: int = CLIP_SIZE,
    min_window: float = 0.7,
) -> tuple[NDArray[np.uint8], NDArray[np.float64]]:
    """One augmented (T, size, size, 3) clip and its keypoints in its pixels (module docstring)."""
    matrix, x0, y0, scale = random_window(crops.shape[1], size, rng, min_window)
    flip = rng.random() < 0.5
    out = np.empty((crops.shape[0], size, size, 3), dtype=np.uint8)
    points = keypoints.astype(np.float64).copy()
    points[..., 0] = (points[..., 0] - x0) * scale
    points[..., 1] = (points[..., 1] - y0) * scale
    for t, frame in enumerate(crops):
        warped = cv2.warpAffine(frame, matrix, (size, size), flags=cv2.INTER_LINEAR)
        gain = rng.uniform(0.85, 1.15)
        offset = rng.uniform(-12.0, 12.0)
        tint = np.array([rng.uniform(0.95, 1.05) for _ in range(3)], dtype=np.float32)
        jittered = np.asarray(warped, dtype=np.float32) * gain * tint + offset
        out[t] = np.clip(jittered, 0, 255).astype(np.uint8)
    if flip:
        out = out[:, :, ::-1].copy()
        points[..., 0] = size - points[..., 0]
        points[..., [1, 2], :] = points[..., [2, 1], :]  # the left arm tip becomes the right
    return out, points


REVERSED_LABEL = {"grasp": "release", "release": "grasp", "none": "none"}


def reverse_clip(
    clip: NDArray[np.uint8], points: NDArray[np.float64], label: int
) -> tuple[NDArray[np.uint8], NDArray[np.float64], int]:
    """The clip and its keypoints played backwards, and the label of what that shows."""
    reversed_label = LABELS.index(REVERSED_LABEL[LABELS[label]])
    return clip[::-1].copy(), points[::-1].copy(), reversed_label


def centre_clip(
    crops: NDArray[np.uint8], keypoints: NDArray[np.float32], size: int = CLIP_SIZE
) -> tuple[NDArray[np.uint8], NDArray[np.float64]]:
    """The inference window of a stored clip, and its keypoints in its pixels."""
    stored = crops.shape[1]
    first = (stored - size) // 2
    points = keypoints.astype(np.float64).copy()
    points[..., :2] -= first
    return centre_window(crops, size), points


def clip_tensor(clips: Sequence[NDArray[np.uint8]]) -> Tensor:
    """(T, H, W, 3) uint8 RGB clips -> (B, 3, T, H, W) float in [0, 1]."""
    stacked = torch.from_numpy(np.stack(clips))
    return stacked.permute(0, 4, 1, 2, 3).float().div_(255.0).contiguous()


def activity_loss(
    net: ActivityNet, clips: Tensor, labels: Tensor, heat: Tensor, ssim_weight: float
) -> dict[str, Tensor]:
    out = net(clips)
    cross_entropy = functional.cross_entropy(out.logits, labels)
    parts = {"cross_entropy": cross_entropy}
    total = cross_entropy
    if net.config.variant == "kpga":
        assert out.spatial is not None
        target = heatmap_at(heat, out.spatial.shape[1], out.spatial.shape[2])
        alignment = ssim_loss(out.spatial, target)
        parts["ssim"] = alignment
        total = total + ssim_weight * alignment
    parts["total"] = total
    return parts


def _balanced_order(labels: NDArray[np.int64], count: int, rng: random.Random) -> list[int]:
    by_class = [np.flatnonzero(labels == c).tolist() for c in range(len(LABELS))]
    present = [members for members in by_class if members]
    return [rng.choice(present[k % len(present)]) for k in range(count)]


def train_activity(
    train: ClipSet,
    config: ActivityTrainConfig,
    *,
    net_config: ActivityNetConfig | None = None,
    log: Callable[[str], None] = print,
) -> ActivityNet:
    if len(train) == 0:
        raise ValueError("no training clips")
    torch.manual_seed(config.seed)
    rng = random.Random(config.seed)
    net = ActivityNet(net_config or ActivityNetConfig(variant=config.variant))
    optimizer = torch.optim.AdamW(
        net.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay
    )
    steps_per_epoch = max(1, len(train) // config.batch)
    total = steps_per_epoch * config.epochs
    step = 0
    net.train()
    for epoch in range(config.epochs):
        began = time.perf_counter()
        order = _balanced_order(train.labels, steps_per_epoch * config.batch, rng)
        rng.shuffle(order)
        sums: dict[str, float] = defaultdict(float)
        for first in range(0, len(order), config.batch):
            chosen = order[first : first + config.batch]
            clips, heats, labels = [], [], []
            for k in chosen:
                clip, points = augment_clip(
                    train.crops[k], train.keypoints[k], rng, min_window=config.min_window
                )
                label = int(train.labels[k])
                if rng.random() < config.reverse_time:
                    clip, points, label = reverse_clip(clip, points, label)
                clips.append(clip)
                heats.append(keypoint_heatmap(points))
                labels.append(label)
            for group in optimizer.param_groups:
                group["lr"] = warmup_cosine(
                    step, total, config.learning_rate, config.warmup_steps, 0.02
                )
            parts = activity_loss(
                net,
                clip_tensor(clips),
                torch.tensor(labels, dtype=torch.int64),
                torch.from_numpy(np.stack(heats)),
                config.ssim_weight,
            )
            optimizer.zero_grad(set_to_none=True)
            parts["total"].backward()  # type: ignore[no-untyped-call]
            nn.utils.clip_grad_norm_(net.parameters(), 5.0)
            optimizer.step()
            step += 1
            for name, value in parts.items():
                sums[name] += float(value.detach())
        shown = " ".join(f"{k} {v / steps_per_epoch:.4f}" for k, v in sums.items())
        log(f"epoch {epoch + 1}/{config.epochs} {shown} ({time.perf_counter() - began:.0f} s)")
    return net.eval()


@torch.no_grad()
def predict(net: ActivityNet, clips: ClipSet, batch: int = 32) -> NDArray[np.float64]:
    """Class probabilities (N, 3) of every clip's centre window."""
    net.eval()
    rows = []
    for first in range(0, len(clips), batch):
        window = [centre_window(c) for c in clips.crops[first : first + batch]]
        rows.append(torch.softmax(net(clip_tensor(window)).logits, dim=1).double().numpy())
    return np.concatenate(rows) if rows else np.zeros((0, len(LABELS)))


def interval_key(record: ClipRecord) -> tuple[str, str, str, str]:
    """One interval's views share this (a run's truth and pipeline cuts are apart)."""
    return record.source, record.run, record.crane, record.start


def fuse_views(
    probabilities: NDArray[np.float64], records: Sequence[ClipRecord]
) -> dict[tuple[str, str, str, str], NDArray[np.float64]]:
    """Each interval's fused class probabilities: the mean over the views that saw it."""
    groups: dict[tuple[str, str, str, str], list[int]] = defaultdict(list)
    for k, record in enumerate(records):
        groups[interval_key(record)].append(k)
    return {key: probabilities[rows].mean(axis=0) for key, rows in groups.items()}


@dataclass
class Accuracy:
    correct: dict[str, int] = field(default_factory=lambda: dict.fromkeys(LABELS, 0))
    total: dict[str, int] = field(default_factory=lambda: dict.fromkeys(LABELS, 0))

    def add(self, truth: str, predicted: str) -> None:
        self.total[truth] += 1
        self.correct[truth] += int(truth == predicted)

    @property
    def overall(self) -> float | None:
        count = sum(self.total.values())
        return sum(self.correct.values()) / count if count else None

    def of(self, label: str) -> float | None:
        return self.correct[label] / self.total[label] if self.total[label] else None

    def to_json(self) -> dict[str, Any]:
        return {
            "overall": self.overall,
            "count": sum(self.total.values()),
            "per_class": {label: self.of(label) for label in LABELS},
            "counts": dict(self.total),
        }


@dataclass(frozen=True)
class ActivityEvaluation:
    views: Accuracy
    intervals: Accuracy
    by_source: dict[str, ActivityEvaluation] = field(default_factory=dict)
    """The same per ``ClipRecord.source``, when the clips come from more than one."""

    def to_json(self) -> dict[str, Any]:
        figures: dict[str, Any] = {
            "view_clips": self.views.to_json(),
            "intervals": self.intervals.to_json(),
        }
        if self.by_source:
            figures["by_source"] = {k: v.to_json() for k, v in self.by_source.items()}
        return figures


def evaluate(net: ActivityNet, clips: ClipSet) -> ActivityEvaluation:
    return score(predict(net, clips), clips.records)


def score(probabilities: NDArray[np.float64], records: Sequence[ClipRecord]) -> ActivityEvaluation:
    """Accuracy per view clip and per interval (views fused) of (N, 3) class probabilities,
    and per source of the clips if they come from more than one."""
    sources = sorted({r.source for r in records})
    by_source = {}
    if len(sources) > 1:
        for source in sources:
            rows = [k for k, r in enumerate(records) if r.source == source]
            by_source[source] = score(probabilities[rows], [records[k] for k in rows])
    views = Accuracy()
    for record, row in zip(records, probabilities, strict=True):
        views.add(record.label, LABELS[int(np.argmax(row))])
    labels = {interval_key(r): r.label for r in records}
    intervals = Accuracy()
    for key, row in fuse_views(probabilities, records).items():
        intervals.add(labels[key], LABELS[int(np.argmax(row))])
    return ActivityEvaluation(views, intervals, by_source)


def export_activity_onnx(net: ActivityNet, path: Path) -> None:
    """Write ``ExportedActivityNet`` (opset 17, dynamic batch) with its input layout as metadata."""
    c = net.config
    layout = {"labels": list(LABELS), "frames": c.frames, "size": c.size, "config": asdict(c)}
    write_onnx(
        ExportedActivityNet(net.eval()),
        torch.zeros(1, 3, c.frames, c.size, c.size),
        path,
        "clips",
        ("probabilities", "attention"),
        {"forgetrace_activity": layout},
    )
