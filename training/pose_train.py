"""Training ``training.pose_model.PoseNet`` on a YOLO-pose dataset, and its ONNX export.

``train_pose(dataset, work_dir, config)`` runs ``config.steps`` steps of AdamW on batches of
augmented crops (``training.pose_data``), with a linear warm-up then a cosine decay of the
learning rate, and keeps an exponential moving average of the weights (the EMA is what gets
exported: on a short schedule it is clearly better than the last step's weights). Everything
random is seeded from ``config.seed``. A checkpoint is written to ``work_dir`` every
``checkpoint_every`` steps and training resumes from it, so an interrupted run loses minutes,
not the hour.

The loss (``pose_loss``) is CenterNet's: the penalty-reduced focal loss on the centre heat maps
(alpha 2, beta 4) over the number of object centres, L1 on the box and keypoint regressions at
the regression cells weighted by their Gaussian, and binary cross-entropy of the keypoint
visibility there (a crane's two arm tips scored as an unordered pair, the better of the two
orders: see ``training.pose_data.Targets.symmetric``); plus 1 - IoU of the boxes at those
cells (weight 2), because a far crane's box is 6 px wide and one pixel of L1 error is a small
loss there but halves the IoU that mAP@0.5 is scored on. The keypoint heat maps get the same
focal loss over the number of visible keypoints and their sub-cell offsets L1 at the peak cells.

``export_onnx`` writes ``ExportedPoseNet`` (decoding inside the graph) with a dynamic batch
axis, and records the layout ``workers.pose`` needs in the file's metadata (``forgetrace_layout``,
JSON), so the inference side reads the model with its path alone.
"""

from __future__ import annotations

import copy
import math
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional

from sim.datasets import FLIP_IDX
from training.onnx_export import warmup_cosine, write_onnx
from training.pose_data import Augmenter, LabelledImage, Targets, encode_targets, read_split
from training.pose_model import (
    CLASS_COUNT,
    DEFAULT_REFINEMENT,
    KEYPOINTS,
    STRIDE,
    ExportedPoseNet,
    KeypointRefinement,
    PoseNet,
    PoseNetConfig,
    RawMaps,
)
from workers.pose import DEFAULT_CLASS_KEYPOINTS

TIP_SWAP = FLIP_IDX
"""The crane's keypoint slots with its two arm tips exchanged (the dataset's flip order)."""


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 5000
    batch: int = 16
    crop: int = 288
    learning_rate: float = 2e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    ema_decay: float = 0.998
    seed: int = 0
    checkpoint_every: int = 100
    input_height: int = 480
    input_width: int = 640
    """The exported model's input (the twin's frames: no resizing at inference)."""


@dataclass(frozen=True)
class TrainResult:
    steps: int
    seconds: float
    """Wall time of this call (a resumed run counts only its own part)."""
    final_losses: dict[str, float]
    checkpoint: Path


Batch = dict[str, Tensor]


def collate(images: Sequence[np.ndarray], targets: Sequence[Targets]) -> Batch:
    def stack(name: str) -> Tensor:
        return torch.from_numpy(np.stack([getattr(t, name) for t in targets]))

    pixels = torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float().div_(255.0)
    return {
        "images": pixels.contiguous(),
        "heat": stack("heat"),
        "weight": stack("weight"),
        "box": stack("box"),
        "keypoints": stack("keypoints"),
        "keypoint_mask": stack("keypoint_mask"),
        "symmetric": stack("symmetric"),
        "keypoint_heat": stack("keypoint_heat"),
        "keypoint_offset": stack("keypoint_offset"),
        "keypoint_peak": stack("keypoint_peak"),
    }


def focal_loss(logits: Tensor, heat: Tensor) -> Tensor:
    """CenterNet's penalty-reduced focal loss (alpha 2, beta 4) over the number of peaks."""
    positive = heat.eq(1.0).float()
    log_p = functional.logsigmoid(logits)
    log_not_p = functional.logsigmoid(-logits)
    p = torch.sigmoid(logits)
    peaks = positive.sum().clamp(min=1.0)
    return (
        -(
            (1 - p).pow(2) * log_p * positive
            + p.pow(2) * log_not_p * (1 - heat).pow(4) * (1 - positive)
        ).sum()
        / peaks
    )


def pose_loss(maps: RawMaps, batch: Batch) -> dict[str, Tensor]:
    focal = focal_loss(maps.scores, batch["heat"])
    keypoint_heat = focal_loss(maps.keypoint_heat, batch["keypoint_heat"])
    peak = batch["keypoint_peak"]
    keypoint_offset = (
        (maps.keypoint_offset - batch["keypoint_offset"]).abs() * peak.repeat_interleave(2, dim=1)
    ).sum() / (2 * peak.sum()).clamp(min=1.0)

    weight = batch["weight"][:, None]
    cells = weight.sum().clamp(min=1.0)
    box = ((maps.box - batch["box"]).abs() * weight).sum() / (4 * cells)
    overlap = ((1.0 - box_iou(maps.box, batch["box"])) * batch["weight"]).sum() / cells
    labelled = batch["keypoint_mask"]
    # A crane's arm tips are an unordered pair (pose_data.Targets.symmetric): score each crane
    # cell against the better of the two orders.
    swapped_labelled = labelled[:, list(TIP_SWAP)]
    swapped_keypoints = batch["keypoints"][:, [c for m in TIP_SWAP for c in (2 * m, 2 * m + 1)]]

    def keypoint_error(target: Tensor, mask: Tensor) -> Tensor:
        return ((maps.keypoints - target).abs() * mask.repeat_interleave(2, dim=1)).sum(dim=1)

    direct = keypoint_error(batch["keypoints"], labelled)
    swapped = keypoint_error(swapped_keypoints, swapped_labelled)
    swap = (batch["symmetric"] > 0) & (swapped < direct)
    error = torch.where(swap, swapped, direct)
    chosen = torch.where(swap[:, None], swapped_labelled, labelled)
    labelled_weight = (chosen * weight).repeat_interleave(2, dim=1).sum().clamp(min=1.0)
    keypoints = (error * batch["weight"]).sum() / labelled_weight
    visibility = (
        functional.binary_cross_entropy_with_logits(maps.visibility, chosen, reduction="none")
        * weight
    ).sum() / (KEYPOINTS * cells)
    total = (
        focal + box + 2.0 * overlap + keypoints + 0.5 * visibility + keypoint_heat + keypoint_offset
    )
    return {
        "total": total,
        "focal": focal,
        "box": box,
        "iou": overlap,
        "keypoints": keypoints,
        "visibility": visibility,
        "keypoint_heat": keypoint_heat,
        "keypoint_offset": keypoint_offset,
    }


def box_iou(predicted: Tensor, target: Tensor) -> Tensor:
    """IoU per cell of two (B, 4, H, W) box maps (dx, dy, lw, lh), in stride units."""

    def corners(box: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        size = torch.exp(box[:, 2:4].clamp(max=8.0))
        half_w, half_h = size[:, 0] / 2, size[:, 1] / 2
        x, y = box[:, 0], box[:, 1]
        return x - half_w, y - half_h, x + half_w, y + half_h, size[:, 0] * size[:, 1]

    px0, py0, px1, py1, parea = corners(predicted)
    tx0, ty0, tx1, ty1, tarea = corners(target)
    width = (torch.minimum(px1, tx1) - torch.maximum(px0, tx0)).clamp(min=0)
    height = (torch.minimum(py1, ty1) - torch.maximum(py0, ty0)).clamp(min=0)
    inter = width * height
    return inter / (parea + tarea - inter).clamp(min=1e-9)


def learning_rate(step: int, config: TrainConfig) -> float:
    return warmup_cosine(step, config.steps, config.learning_rate, config.warmup_steps, 0.05)


class WeightAverage:
    """An exponential moving average of a model's weights (buffers copied as they are)."""

    def __init__(self, model: nn.Module, decay: float) -> None:
        self.model = copy.deepcopy(model).eval()
        self.decay = decay
        for p in self.model.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def update(self, model: nn.Module, step: int) -> None:
        decay = self.decay * (1 - math.exp(-(step + 1) / 200))
        for mine, theirs in zip(
            self.model.state_dict().values(), model.state_dict().values(), strict=True
        ):
            if mine.dtype.is_floating_point:
                mine.mul_(decay).add_(theirs.detach(), alpha=1 - decay)
            else:
                mine.copy_(theirs)


def _make_batch(
    items: Sequence[LabelledImage], augment: Augmenter, size: int, rng: random.Random
) -> Batch:
    crops = [augment(rng.choice(items), rng) for _ in range(size)]
    return collate([c.image for c in crops], [encode_targets(c) for c in crops])


def train_pose(
    dataset: Path,
    work_dir: Path,
    config: TrainConfig,
    *,
    net_config: PoseNetConfig | None = None,
    log: Callable[[str], None] = print,
) -> TrainResult:
    """Train (or resume) in ``work_dir``; returns where the final checkpoint is."""
    started = time.perf_counter()
    items = read_split(dataset, "train")
    work_dir.mkdir(parents=True, exist_ok=True)
    checkpoint = work_dir / "checkpoint.pt"
    torch.manual_seed(config.seed)
    net = PoseNet(net_config)
    average = WeightAverage(net, config.ema_decay)
    optimizer = torch.optim.AdamW(
        net.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay
    )
    rng = random.Random(config.seed)
    step = 0
    losses: dict[str, float] = {}
    if checkpoint.is_file():
        state = torch.load(checkpoint, weights_only=False)
        if state["config"] != asdict(config):
            raise ValueError(
                f"{checkpoint} was written with another training configuration; "
                "use a fresh work folder"
            )
        net.load_state_dict(state["net"])
        average.model.load_state_dict(state["average"])
        optimizer.load_state_dict(state["optimizer"])
        rng.setstate(state["rng"])
        torch.set_rng_state(state["torch_rng"])
        step = state["step"]
        losses = dict(state.get("losses", {}))
        log(f"resuming at step {step} from {checkpoint}")
    augment = Augmenter(crop_size=config.crop)
    net.train()
    running: dict[str, list[float]] = {}
    tick = time.perf_counter()
    while step < config.steps:
        for group in optimizer.param_groups:
            group["lr"] = learning_rate(step, config)
        batch = _make_batch(items, augment, config.batch, rng)
        parts = pose_loss(net(batch["images"]), batch)
        optimizer.zero_grad(set_to_none=True)
        parts["total"].backward()  # type: ignore[no-untyped-call]
        nn.utils.clip_grad_norm_(net.parameters(), 10.0)
        optimizer.step()
        average.update(net, step)
        step += 1
        for name, value in parts.items():
            running.setdefault(name, []).append(float(value.detach()))
        if step % config.checkpoint_every == 0 or step == config.steps:
            losses = {name: float(np.mean(values)) for name, values in running.items()}
            done = len(running["total"])
            running = {}
            _save(checkpoint, net, average, optimizer, rng, step, config, losses)
            rate = done / max(time.perf_counter() - tick, 1e-9)
            tick = time.perf_counter()
            shown = " ".join(f"{k} {v:.4f}" for k, v in losses.items())
            log(f"step {step}/{config.steps} {shown} ({rate:.2f} steps/s, checkpoint included)")
    return TrainResult(step, time.perf_counter() - started, losses, checkpoint)


def _save(
    path: Path,
    net: PoseNet,
    average: WeightAverage,
    optimizer: torch.optim.Optimizer,
    rng: random.Random,
    step: int,
    config: TrainConfig,
    losses: dict[str, float],
) -> None:
    net_config: PoseNetConfig = net.config
    state = {
        "net": net.state_dict(),
        "average": average.model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "rng": rng.getstate(),
        "torch_rng": torch.get_rng_state(),
        "step": step,
        "losses": losses,
        "config": asdict(config),
        "net_config": asdict(net_config),
    }
    partial = path.with_suffix(".partial")
    torch.save(state, partial)
    partial.replace(path)


def load_average(checkpoint: Path) -> PoseNet:
    """The weight average stored in a training checkpoint, ready to export."""
    state = torch.load(checkpoint, weights_only=False)
    net_config = state["net_config"]
    net = PoseNet(
        PoseNetConfig(
            widths=tuple(net_config["widths"]),
            depths=tuple(net_config["depths"]),
            neck=net_config["neck"],
        )
    )
    net.load_state_dict(state["average"])
    return net.eval()


def layout_metadata() -> dict[str, Any]:
    return {
        "layout": "forgetrace",
        "stride": STRIDE,
        "class_count": CLASS_COUNT,
        "keypoints_per_object": KEYPOINTS,
        # The dataset's slots, which are the inference side's defaults: the door's edges are
        # model keypoints 1 and 2.
        "class_keypoints": {str(k): list(v) for k, v in DEFAULT_CLASS_KEYPOINTS.items()},
    }


def export_onnx(
    net: PoseNet,
    path: Path,
    height: int,
    width: int,
    refinement: KeypointRefinement | None = DEFAULT_REFINEMENT,
) -> None:
    """Write the decoding model to ``path`` (opset 17, dynamic batch, layout in metadata)."""
    write_onnx(
        ExportedPoseNet(net.eval(), height, width, refinement),
        torch.zeros(1, 3, height, width),
        path,
        "images",
        ("output0",),
        {
            "forgetrace_layout": layout_metadata(),
            "forgetrace_keypoint_refinement": None if refinement is None else asdict(refinement),
        },
    )
