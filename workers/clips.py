"""Activity clips: the crane's crop, frame by frame, over an activity proposal.

The paper crops each proposal's video to the crane's box (section 3.2.2) so the classifier sees
the gripper and the workpiece, not the hall. Here every frame is cropped on its own, around that
frame's crane box: a square of side ``side_factor`` times the box's longer side (at least
``min_box_px``), centred on the box, resampled to ``size`` pixels, grey where it leaves the
image. Cropping per frame, rather than once around the union of the clip's boxes, lets the live
pipeline cut each crop as the frame arrives and keep 12 KB instead of the frame, and lets the
classifier look at an open proposal while it grows (issue 5's streaming recognition).

A clip is ``CLIP_FRAMES`` crops sampled evenly over the proposal's frames (repeated when it has
fewer), with the crane's keypoints in crop pixels, from which ``keypoint_heatmap`` draws the map
that KPGA's attention is trained against (eq. 11).

Training stores crops at ``STORED_SIDE_FACTOR`` and ``STORED_SIZE`` (a wider window) so that
augmentation can take a random window inside it; ``centre_window`` is the window inference uses
(the classifier's own ``side_factor``), so both see the crane at the same scale.

Pure: numpy and OpenCV on arrays, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

CLIP_FRAMES = 16
CLIP_SIZE = 64
"""The classifier's input: ``CLIP_FRAMES`` crops of ``CLIP_SIZE`` x ``CLIP_SIZE`` RGB."""
SIDE_FACTOR = 2.0
"""The crop's side over the box's longer side: the box and half of it again on every side."""
MIN_BOX_PX = 16.0
"""A far crane's box is 6 px wide; its crop still shows 32 px of the scene around it."""
MIN_VIEW_FRAMES = 4
"""A camera contributes a view clip to an interval only if it saw the crane in this many of
the interval's frames, in training and at inference alike."""
STORED_SIZE = 80
STORED_SIDE_FACTOR = SIDE_FACTOR * STORED_SIZE / CLIP_SIZE
"""Training crops: the inference window is their centre ``CLIP_SIZE`` pixels."""
PAD_VALUE = 114
HEATMAP_SIGMA_PX = 2.5
"""Of each keypoint's Gaussian, in pixels of a ``CLIP_SIZE`` crop."""


@dataclass(frozen=True)
class CropWindow:
    """A square window on the source image: centre and side in source pixels."""

    cx: float
    cy: float
    side: float

    @property
    def x0(self) -> float:
        return self.cx - self.side / 2

    @property
    def y0(self) -> float:
        return self.cy - self.side / 2

    def to_crop(self, points: NDArray[np.float64], size: int) -> NDArray[np.float64]:
        """Source-pixel (N, 2) points in the pixels of this window resampled to ``size``."""
        scale = size / self.side
        out: NDArray[np.float64] = (
            np.asarray(points, dtype=np.float64) - [self.x0, self.y0]
        ) * scale
        return out


def crop_window(
    box_xyxy: Sequence[float], side_factor: float = SIDE_FACTOR, min_box_px: float = MIN_BOX_PX
) -> CropWindow:
    x0, y0, x1, y1 = (float(v) for v in box_xyxy)
    if not (x1 >= x0 and y1 >= y0) or not all(map(math.isfinite, (x0, y0, x1, y1))):
        raise ValueError(f"not a box: {tuple(box_xyxy)}")
    longer = max(x1 - x0, y1 - y0, min_box_px)
    return CropWindow((x0 + x1) / 2, (y0 + y1) / 2, longer * side_factor)


def crop(image: NDArray[np.uint8], window: CropWindow, size: int) -> NDArray[np.uint8]:
    """The window of ``image`` (H, W, 3) resampled to (size, size, 3), grey outside the image."""
    scale = size / window.side
    # One affine warp does the crop, the padding and the resampling; INTER_AREA would be better
    # for shrinking, but warpAffine has no area mode and the crops rarely shrink much.
    matrix = np.array(
        [[scale, 0.0, -window.x0 * scale], [0.0, scale, -window.y0 * scale]], dtype=np.float64
    )
    out = cv2.warpAffine(
        image,
        matrix,
        (size, size),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=(PAD_VALUE, PAD_VALUE, PAD_VALUE),
    )
    return np.asarray(out, dtype=np.uint8)


def centre_window(crops: NDArray[np.uint8], size: int = CLIP_SIZE) -> NDArray[np.uint8]:
    """The centre ``size`` pixels of stored crops (..., S, S, 3): what inference would cut."""
    stored = crops.shape[-2]
    if stored < size:
        raise ValueError(f"crops of {stored} px have no centre {size} px window")
    first = (stored - size) // 2
    window: NDArray[np.uint8] = crops[..., first : first + size, first : first + size, :]
    return window


def sample_positions(count: int, frames: int = CLIP_FRAMES) -> NDArray[np.int64]:
    """``frames`` positions spread evenly over ``count`` (>= 1) items, first and last included."""
    if count < 1:
        raise ValueError("a clip needs at least one frame")
    positions: NDArray[np.int64] = np.rint(np.linspace(0, count - 1, frames)).astype(np.int64)
    return positions


def keypoint_heatmap(
    keypoints: NDArray[np.float64], size: int = CLIP_SIZE, sigma_px: float = HEATMAP_SIGMA_PX
) -> NDArray[np.float32]:
    """(T, K, 3) keypoints (x, y in crop pixels, visibility) -> (T, size, size) maps in [0, 1].

    Per frame the maximum of a Gaussian at each keypoint with visibility > 0 (a hidden arm tip
    is still where the attention belongs); a frame without keypoints is all 0.
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.ndim != 3 or kp.shape[2] != 3:
        raise ValueError(f"keypoints must be (T, K, 3), got {kp.shape}")
    grid = np.arange(size, dtype=np.float64) + 0.5
    maps = np.zeros((kp.shape[0], size, size), dtype=np.float32)
    for t in range(kp.shape[0]):
        for x, y, v in kp[t]:
            if v <= 0:
                continue
            gx = np.exp(-((grid - x) ** 2) / (2 * sigma_px**2))
            gy = np.exp(-((grid - y) ** 2) / (2 * sigma_px**2))
            np.maximum(maps[t], (gy[:, None] * gx[None, :]).astype(np.float32), out=maps[t])
    return maps
