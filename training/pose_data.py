"""Training samples for ``training.pose_model``: YOLO-pose labels in, augmented crops and the
centre-point targets out.

``read_split(dataset, "train")`` reads ``sim.datasets.export_yolo_pose``'s layout (labels are
normalised; here everything is in pixels). ``Augmenter`` makes one training crop from a sample:
random scale, a crop that usually holds an object (cranes are few and small, so crops are aimed
at them more often than at the doors), a horizontal flip with the dataset's ``flip_idx`` and
photometric jitter (gain, offset, per-channel tint, gamma, noise, blur) beyond what the twin's
realism already varies. ``encode_targets`` turns a crop's objects into the maps the loss reads
(``Targets``), with the same cell geometry as ``ExportedPoseNet`` decodes:

- ``heat`` (nc, H, W): per class the maximum over its objects of an elliptical Gaussian around the
  object's centre cell, peak exactly 1 there, sigma a sixth of the box size per axis in cells, at
  least ``MIN_SIGMA`` (CenterNet's training target, after TTFNet's size-shaped Gaussians);
- ``weight`` (H, W): where the box and keypoints are regressed, the cells where an object's
  Gaussian is at least ``REGRESSION_LEVEL`` (the centre cell always), weighted by it, so the cell
  beside the peak that wins at inference also learns a box;
- ``box`` (4, H, W), ``keypoints`` (2k, H, W), ``keypoint_mask`` (k, H, W) (labelled: v > 0) in
  the stride units of ``training.pose_model``'s module docstring;
- ``symmetric`` (H, W): the cells that regress a crane. Its tongs are symmetric and which arm is
  "left" (smaller y) appears on the left of one camera's image, on the right of the camera
  facing it and one behind the other in a transverse view, so the loss takes the arm tips as an
  unordered pair there (``training.pose_train.pose_loss``);
- ``keypoint_heat`` (``HEAT_CHANNELS``, H, W): per keypoint kind (``HEAT_CHANNEL_OF_SLOT``) the
  maximum of a round Gaussian around the cell of each *visible* keypoint (v = 2; a hidden one is
  the regression's guess, not something the map can see), peak exactly 1 there, sigma a tenth of
  the object's shorter side in cells, at least ``MIN_KEYPOINT_SIGMA``; ``keypoint_offset``
  (2 x channels, H, W) and ``keypoint_peak`` (channels, H, W): the keypoint's x, y around the
  centre of its cell, learnt at those peak cells only.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from sim.datasets import FLIP_IDX
from training.pose_model import CLASS_COUNT, HEAT_CHANNEL_OF_SLOT, HEAT_CHANNELS, KEYPOINTS, STRIDE
from workers.detections import CRANE

MIN_SIGMA = 0.6
MIN_KEYPOINT_SIGMA = 0.5
REGRESSION_LEVEL = 0.5


class PoseDataError(RuntimeError):
    """A dataset that cannot be read; names the file."""


@dataclass(frozen=True)
class LabelledImage:
    path: Path
    classes: NDArray[np.int64]
    """(N,)"""
    boxes: NDArray[np.float32]
    """(N, 4) x0, y0, x1, y1 in pixels."""
    keypoints: NDArray[np.float32]
    """(N, k, 3) x, y in pixels, v (0 unlabelled, 1 hidden, 2 visible)."""


def parse_label_file(
    path: Path, width: int, height: int
) -> tuple[NDArray[np.int64], NDArray[np.float32], NDArray[np.float32]]:
    """One YOLO-pose label file -> (classes, boxes, keypoints) in pixels."""
    classes, boxes, keypoints = [], [], []
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip():
            continue
        values = line.split()
        if len(values) != 5 + 3 * KEYPOINTS:
            raise PoseDataError(
                f"{path}:{number}: {len(values)} values, expected {5 + 3 * KEYPOINTS} "
                f"(class, box, {KEYPOINTS} keypoints)"
            )
        try:
            cls = int(values[0])
            numbers = [float(v) for v in values[1:]]
        except ValueError as exc:
            raise PoseDataError(f"{path}:{number}: not a number: {exc}") from exc
        if not 0 <= cls < CLASS_COUNT:
            raise PoseDataError(f"{path}:{number}: class {cls} is not in 0..{CLASS_COUNT - 1}")
        if not all(math.isfinite(v) for v in numbers):
            raise PoseDataError(f"{path}:{number}: a value is not finite")
        cx, cy, w, h = numbers[:4]
        if w < 0 or h < 0:
            raise PoseDataError(f"{path}:{number}: negative box size {w:g} x {h:g}")
        bad = [v for v in numbers[6::3] if v not in (0.0, 1.0, 2.0)]
        if bad:
            raise PoseDataError(f"{path}:{number}: keypoint visibility {bad[0]:g} is not 0, 1 or 2")
        classes.append(cls)
        boxes.append(
            [
                (cx - w / 2) * width,
                (cy - h / 2) * height,
                (cx + w / 2) * width,
                (cy + h / 2) * height,
            ]
        )
        kp = np.asarray(numbers[4:], dtype=np.float32).reshape(KEYPOINTS, 3)
        kp[:, 0] *= width
        kp[:, 1] *= height
        keypoints.append(kp)
    return (
        np.asarray(classes, dtype=np.int64),
        np.asarray(boxes, dtype=np.float32).reshape(-1, 4),
        np.asarray(keypoints, dtype=np.float32).reshape(-1, KEYPOINTS, 3),
    )


def read_split(dataset: Path, split: str) -> list[LabelledImage]:
    """Every image of ``dataset/images/<split>`` with its labels (in pixels)."""
    image_dir = dataset / "images" / split
    if not image_dir.is_dir():
        raise PoseDataError(f"{image_dir}: no such folder (a yolo-pose dataset has images/{split})")
    items = []
    for image_path in sorted(p for p in image_dir.iterdir() if p.suffix in (".jpg", ".png")):
        label = dataset / "labels" / split / f"{image_path.stem}.txt"
        if not label.is_file():
            raise PoseDataError(f"{label}: missing label file for {image_path.name}")
        height, width = _image_size(image_path)
        classes, boxes, keypoints = parse_label_file(label, width, height)
        items.append(LabelledImage(image_path, classes, boxes, keypoints))
    if not items:
        raise PoseDataError(f"{image_dir}: no images")
    return items


def _image_size(path: Path) -> tuple[int, int]:
    # A full decode (a few ms a frame, once per image at start-up): the reduced decodes that
    # would be faster round sizes that are not multiples of 8, and the labels scale with it.
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise PoseDataError(f"{path}: OpenCV cannot read the image")
    return int(image.shape[0]), int(image.shape[1])


def load_rgb(path: Path) -> NDArray[np.uint8]:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise PoseDataError(f"{path}: OpenCV cannot read the image")
    return np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2RGB), dtype=np.uint8)


@dataclass(frozen=True)
class Crop:
    image: NDArray[np.uint8]
    """(H, W, 3) RGB."""
    classes: NDArray[np.int64]
    boxes: NDArray[np.float32]
    keypoints: NDArray[np.float32]


@dataclass(frozen=True)
class Augmenter:
    crop_size: int = 320
    scale_range: tuple[float, float] = (0.8, 1.25)
    aimed_share: float = 0.6
    """Share of crops aimed at an object; the rest are placed uniformly."""
    crane_weight: float = 4.0

    def __call__(self, item: LabelledImage, rng: random.Random) -> Crop:
        image = load_rgb(item.path)
        boxes, keypoints = item.boxes.copy(), item.keypoints.copy()
        scale = rng.uniform(*self.scale_range)
        if abs(scale - 1.0) > 1e-3:
            image = np.asarray(
                cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR),
                dtype=np.uint8,
            )
            boxes *= scale
            keypoints[:, :, :2] *= scale
        height, width = image.shape[:2]
        size = self.crop_size
        if height < size or width < size:
            padded = np.full((max(height, size), max(width, size), 3), 114, dtype=np.uint8)
            padded[:height, :width] = image
            image, height, width = padded, padded.shape[0], padded.shape[1]
        x0, y0 = self._origin(item.classes, boxes, width, height, rng)
        image = image[y0 : y0 + size, x0 : x0 + size]
        boxes = boxes - np.array([x0, y0, x0, y0], dtype=np.float32)
        keypoints[:, :, 0] -= x0
        keypoints[:, :, 1] -= y0
        if rng.random() < 0.5:
            image = image[:, ::-1]
            boxes = np.stack(
                [size - 1 - boxes[:, 2], boxes[:, 1], size - 1 - boxes[:, 0], boxes[:, 3]], 1
            )
            keypoints = keypoints[:, list(FLIP_IDX)]
            keypoints[:, :, 0] = size - 1 - keypoints[:, :, 0]
        return Crop(_photometric(np.ascontiguousarray(image), rng), item.classes, boxes, keypoints)

    def _origin(
        self,
        classes: NDArray[np.int64],
        boxes: NDArray[np.float32],
        width: int,
        height: int,
        rng: random.Random,
    ) -> tuple[int, int]:
        size = self.crop_size
        if len(classes) and rng.random() < self.aimed_share:
            # Cranes near a camera (wide boxes) are few among the far ones: aim at them more.
            widths = boxes[:, 2] - boxes[:, 0]
            weights = [
                self.crane_weight * (1.0 + min(float(w), 120.0) / 40.0) if c == CRANE else 1.0
                for c, w in zip(classes, widths, strict=True)
            ]
            k = rng.choices(range(len(classes)), weights=weights)[0]
            cx = (boxes[k, 0] + boxes[k, 2]) / 2
            cy = (boxes[k, 1] + boxes[k, 3]) / 2
            x0 = int(cx - rng.uniform(0.15, 0.85) * size)
            y0 = int(cy - rng.uniform(0.15, 0.85) * size)
        else:
            x0, y0 = rng.randint(0, width - size), rng.randint(0, height - size)
        return min(max(x0, 0), width - size), min(max(y0, 0), height - size)


def _photometric(image: NDArray[np.uint8], rng: random.Random) -> NDArray[np.uint8]:
    # Gain, offset, tint and gamma folded into one lookup table per channel (cv2.LUT is a
    # fraction of the float arithmetic's cost, and this runs for every crop of every step).
    levels = np.arange(256, dtype=np.float32)
    gain, offset, gamma = rng.uniform(0.6, 1.4), rng.uniform(-20.0, 20.0), rng.uniform(0.75, 1.33)
    tables = []
    for _ in range(3):
        channel = np.clip(levels * gain * rng.uniform(0.92, 1.08) + offset, 0, 255)
        tables.append(np.clip(255.0 * (channel / 255.0) ** gamma, 0, 255).astype(np.uint8))
    result = np.asarray(cv2.LUT(image, np.stack(tables, axis=1)[:, None, :]), dtype=np.uint8)
    sigma = rng.uniform(0.0, 6.0)
    if sigma > 0.5:
        noise = np.random.default_rng(rng.getrandbits(32)).standard_normal(
            result.shape, dtype=np.float32
        )
        result = np.clip(result + sigma * noise, 0, 255).astype(np.uint8)
    if rng.random() < 0.2:
        blurred = cv2.GaussianBlur(result, (3, 3), rng.uniform(0.3, 1.0))
        result = np.asarray(blurred, dtype=np.uint8)
    return result


@dataclass(frozen=True)
class Targets:
    heat: NDArray[np.float32]
    weight: NDArray[np.float32]
    box: NDArray[np.float32]
    keypoints: NDArray[np.float32]
    keypoint_mask: NDArray[np.float32]
    symmetric: NDArray[np.float32]
    """(H, W) 1 where the cell regresses a crane, whose arm tips are an unordered pair."""
    keypoint_heat: NDArray[np.float32]
    keypoint_offset: NDArray[np.float32]
    keypoint_peak: NDArray[np.float32]


def encode_targets(crop: Crop, stride: int = STRIDE) -> Targets:
    """The training maps of one crop (see the module docstring)."""
    height, width = crop.image.shape[0] // stride, crop.image.shape[1] // stride
    heat = np.zeros((CLASS_COUNT, height, width), dtype=np.float32)
    weight = np.zeros((height, width), dtype=np.float32)
    box = np.zeros((4, height, width), dtype=np.float32)
    keypoints = np.zeros((2 * KEYPOINTS, height, width), dtype=np.float32)
    mask = np.zeros((KEYPOINTS, height, width), dtype=np.float32)
    symmetric = np.zeros((height, width), dtype=np.float32)
    keypoint_heat = np.zeros((HEAT_CHANNELS, height, width), dtype=np.float32)
    keypoint_offset = np.zeros((2 * HEAT_CHANNELS, height, width), dtype=np.float32)
    keypoint_peak = np.zeros((HEAT_CHANNELS, height, width), dtype=np.float32)
    cx_grid = np.arange(width, dtype=np.float32) + 0.5
    cy_grid = np.arange(height, dtype=np.float32) + 0.5
    for cls, (x0, y0, x1, y1), kp in zip(crop.classes, crop.boxes, crop.keypoints, strict=True):
        w, h = max(x1 - x0, 1.0), max(y1 - y0, 1.0)
        sigma = max(min(w, h) / stride / 10, MIN_KEYPOINT_SIGMA)
        for m, channel in enumerate(HEAT_CHANNEL_OF_SLOT[int(cls)]):
            if channel is None or kp[m, 2] != 2:
                continue
            kx, ky = kp[m, 0] / stride, kp[m, 1] / stride
            kj, ki = math.floor(kx), math.floor(ky)
            if not (0 <= kj < width and 0 <= ki < height):
                continue
            gx = np.exp(-((cx_grid - (kj + 0.5)) ** 2) / (2 * sigma * sigma))
            gy = np.exp(-((cy_grid - (ki + 0.5)) ** 2) / (2 * sigma * sigma))
            keypoint_heat[channel] = np.maximum(keypoint_heat[channel], gy[:, None] * gx[None, :])
            keypoint_peak[channel, ki, kj] = 1.0
            keypoint_offset[2 * channel, ki, kj] = kx - (kj + 0.5)
            keypoint_offset[2 * channel + 1, ki, kj] = ky - (ki + 0.5)
        cx, cy = (x0 + x1) / 2 / stride, (y0 + y1) / 2 / stride
        j, i = math.floor(cx), math.floor(cy)
        if not (0 <= j < width and 0 <= i < height):
            continue
        sx = max(w / stride / 6, MIN_SIGMA)
        sy = max(h / stride / 6, MIN_SIGMA)
        gx = np.exp(-((cx_grid - (j + 0.5)) ** 2) / (2 * sx * sx))
        gy = np.exp(-((cy_grid - (i + 0.5)) ** 2) / (2 * sy * sy))
        g = gy[:, None] * gx[None, :]
        heat[cls] = np.maximum(heat[cls], g)
        cells = (g >= REGRESSION_LEVEL) & (g > weight)
        cells[i, j] = weight[i, j] < 1.0  # the centre cell, unless another object's centre
        rows, cols = np.nonzero(cells)
        weight[rows, cols] = g[rows, cols]
        symmetric[rows, cols] = float(cls == CRANE)
        ccx, ccy = cols + 0.5, rows + 0.5
        box[0, rows, cols] = cx - ccx
        box[1, rows, cols] = cy - ccy
        box[2, rows, cols] = math.log(w / stride)
        box[3, rows, cols] = math.log(h / stride)
        for m in range(KEYPOINTS):
            labelled = float(kp[m, 2] > 0)
            mask[m, rows, cols] = labelled
            keypoints[2 * m, rows, cols] = (kp[m, 0] / stride - ccx) * labelled
            keypoints[2 * m + 1, rows, cols] = (kp[m, 1] / stride - ccy) * labelled
    return Targets(
        heat,
        weight,
        box,
        keypoints,
        mask,
        symmetric,
        keypoint_heat,
        keypoint_offset,
        keypoint_peak,
    )
