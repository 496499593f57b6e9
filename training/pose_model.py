"""The project's own pose network: a small single-stage keypoint detector in plain PyTorch.

Centre-point detection after CenterNet (Zhou et al., "Objects as Points", 2019), on one output
grid of stride ``STRIDE`` (8 px): per cell and class a centre score, and per cell the box and the
keypoints of the object centred there. Cranes far down the bay are 6 px wide in a 640 x 480
frame, so the head sits at stride 8 and gets the coarser features added back (a small FPN:
strides 8, 16 and 32 fused top-down), rather than at stride 32 with everything else.

``PoseNet(x)`` returns the raw maps for training (``RawMaps``); ``ExportedPoseNet`` wraps it for
ONNX with the decoding inside the graph, so the file's output is the Ultralytics YOLO-pose raw
layout that ``workers.pose`` already reads, (1, 4 + nc + 3k, A) with A = (H/8)(W/8) cells in
row-major order: box centre x, centre y, width, height in input pixels, nc class scores after
sigmoid and a 3 x 3 local-maximum test (CenterNet's peak extraction, so neighbouring cells of
one object do not all score), then k keypoints as (x, y, visibility after sigmoid). Per cell
(row i, column j) the regressions are in stride units around the cell centre
(c_x, c_y) = (j + 0.5, i + 0.5):

- centre = ((c_x + dx) * s, (c_y + dy) * s), size = (exp(lw) * s, exp(lh) * s);
- keypoint m = ((c_x + kx_m) * s, (c_y + ky_m) * s), visibility sigmoid(kv_m).

Blocks are 3 x 3 convolutions with batch norm and ReLU (dense convolutions: ONNX Runtime runs
them far faster per FLOP on a CPU than depthwise ones), residual where shapes allow.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.nn import functional

STRIDE = 8
CLASS_COUNT = 2
KEYPOINTS = 3


def _conv(cin: int, cout: int, stride: int = 1, kernel: int = 3) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, kernel, stride, kernel // 2, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class _Residual(nn.Module):
    def __init__(self, channels: int) -> None:
        super().__init__()
        self.body = nn.Sequential(
            _conv(channels, channels),
            nn.Conv2d(channels, channels, 3, 1, 1, bias=False),
            nn.BatchNorm2d(channels),
        )

    def forward(self, x: Tensor) -> Tensor:
        return functional.relu(x + self.body(x))


class _Stage(nn.Module):
    """Halve the resolution, then ``depth`` residual blocks."""

    def __init__(self, cin: int, cout: int, depth: int) -> None:
        super().__init__()
        self.down = _conv(cin, cout, stride=2)
        self.blocks = nn.Sequential(*[_Residual(cout) for _ in range(depth)])

    def forward(self, x: Tensor) -> Tensor:
        out: Tensor = self.blocks(self.down(x))
        return out


@dataclass(frozen=True)
class PoseNetConfig:
    widths: tuple[int, int, int, int, int] = (16, 24, 48, 80, 112)
    """Channels at strides 2, 4, 8, 16, 32."""
    depths: tuple[int, int, int, int] = (0, 1, 1, 1)
    """Residual blocks at strides 4, 8, 16, 32."""
    neck: int = 48
    """Channels of the fused stride-8 features and of the head."""


@dataclass(frozen=True)
class RawMaps:
    """The head's outputs, each (B, C, H/8, W/8)."""

    scores: Tensor
    """Class logits, C = nc."""
    box: Tensor
    """dx, dy, lw, lh."""
    keypoints: Tensor
    """kx, ky per keypoint (C = 2k)."""
    visibility: Tensor
    """Visibility logits (C = k)."""


class PoseNet(nn.Module):
    def __init__(self, config: PoseNetConfig | None = None) -> None:
        super().__init__()
        self.config = config or PoseNetConfig()
        w, d, n = self.config.widths, self.config.depths, self.config.neck
        self.stem = _conv(3, w[0], stride=2)
        self.s4 = _Stage(w[0], w[1], d[0])
        self.s8 = _Stage(w[1], w[2], d[1])
        self.s16 = _Stage(w[2], w[3], d[2])
        self.s32 = _Stage(w[3], w[4], d[3])
        self.lateral8 = _conv(w[2], n, kernel=1)
        self.lateral16 = _conv(w[3], n, kernel=1)
        self.lateral32 = _conv(w[4], n, kernel=1)
        self.fuse16 = _conv(n, n)
        self.fuse8 = _conv(n, n)
        self.head = _conv(n, n)
        self.scores = nn.Conv2d(n, CLASS_COUNT, 1)
        self.box = nn.Conv2d(n, 4, 1)
        self.keypoints = nn.Conv2d(n, 2 * KEYPOINTS, 1)
        self.visibility = nn.Conv2d(n, KEYPOINTS, 1)
        # Start every cell at a low centre score (CenterNet's prior), so the focal loss is not
        # swamped by thousands of confident background cells in the first steps.
        assert self.scores.bias is not None
        nn.init.constant_(self.scores.bias, -4.6)

    def forward(self, x: Tensor) -> RawMaps:
        f8 = self.s8(self.s4(self.stem(x)))
        f16 = self.s16(f8)
        f32 = self.s32(f16)
        p16 = self.fuse16(self.lateral16(f16) + _upsample(self.lateral32(f32), f16))
        p8 = self.fuse8(self.lateral8(f8) + _upsample(p16, f8))
        h = self.head(p8)
        return RawMaps(self.scores(h), self.box(h), self.keypoints(h), self.visibility(h))


def _upsample(x: Tensor, like: Tensor) -> Tensor:
    return functional.interpolate(x, size=like.shape[-2:], mode="nearest")


def cell_centres(height: int, width: int) -> tuple[Tensor, Tensor]:
    """(c_x, c_y) of every cell of a (height, width) grid, in stride units, each (1, H, W)."""
    ys = torch.arange(height, dtype=torch.float32) + 0.5
    xs = torch.arange(width, dtype=torch.float32) + 0.5
    cy, cx = torch.meshgrid(ys, xs, indexing="ij")
    return cx[None], cy[None]


class ExportedPoseNet(nn.Module):
    """``PoseNet`` with its decoding, for ONNX: (B, 3, H, W) RGB / 255 -> (B, 4+nc+3k, A)."""

    def __init__(self, net: PoseNet, height: int, width: int) -> None:
        super().__init__()
        if height % 32 or width % 32:
            raise ValueError(f"input {height}x{width}: both sides must be multiples of 32")
        self.net = net
        cx, cy = cell_centres(height // STRIDE, width // STRIDE)
        self.register_buffer("cx", cx)
        self.register_buffer("cy", cy)

    def forward(self, images: Tensor) -> Tensor:
        maps = self.net(images)
        scores = torch.sigmoid(maps.scores)
        peaks = functional.max_pool2d(scores, 3, stride=1, padding=1)
        scores = scores * (scores >= peaks).to(scores.dtype)
        s = float(STRIDE)
        box = maps.box
        centre_x = (self.cx + box[:, 0:1]) * s
        centre_y = (self.cy + box[:, 1:2]) * s
        size = torch.exp(box[:, 2:4].clamp(max=8.0)) * s
        parts = [centre_x, centre_y, size, scores]
        kp = maps.keypoints
        vis = torch.sigmoid(maps.visibility)
        for m in range(KEYPOINTS):
            parts += [
                (self.cx + kp[:, 2 * m : 2 * m + 1]) * s,
                (self.cy + kp[:, 2 * m + 1 : 2 * m + 2]) * s,
                vis[:, m : m + 1],
            ]
        out = torch.cat(parts, dim=1)
        return out.flatten(2)
