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

Keypoints regressed from the centre are coarse where the object is large: a crane crossing the
transverse camera is 20-80 px wide and its arm tips came out 10 px off (median), which is
200-300 mm on the floor. So the network also has CenterNet's keypoint heat maps (its multi-pose
head): per keypoint kind (``HEAT_CHANNEL_OF_SLOT``) a heat map on the same grid with a sub-cell
offset per channel, and the exported graph snaps each regressed keypoint (of the best-scoring
cells) to the nearest peak of its kind's map (``KeypointRefinement``): a peak scoring at least
``min_peak`` within ``gate_fraction`` of the object's longer side (at least ``gate_min_px``).
An object shorter than ``min_object_px`` keeps its regressed keypoints: they lie in one or two
cells, where one heat peak cannot tell them apart, and regression is within 2-3 px there.

Blocks are 3 x 3 convolutions with batch norm and ReLU (dense convolutions: ONNX Runtime runs
them far faster per FLOP on a CPU than depthwise ones), residual where shapes allow.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.nn import functional

from workers.detections import CRANE, DOOR

STRIDE = 8
CLASS_COUNT = 2
KEYPOINTS = 3
HEAT_CHANNELS = 3
"""Keypoint kinds with a heat map: the crane's gripper centre, an arm tip, a door edge."""
HEAT_CHANNEL_OF_SLOT: dict[int, tuple[int | None, ...]] = {
    CRANE: (0, 1, 1),
    DOOR: (None, 2, 2),
}
"""The heat channel of each class's keypoint slots (None: the slot is unused). A crane's two arm
tips share one map, as do a door's two edges: which is which is the regression's to say, the map
only says where such a point is."""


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
    keypoint_heat: Tensor
    """Keypoint heat logits (C = ``HEAT_CHANNELS``)."""
    keypoint_offset: Tensor
    """Sub-cell x, y of each heat channel's keypoint around the cell centre (C = 2 x channels)."""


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
        self.keypoint_head = _conv(n, n)
        self.keypoint_heat = nn.Conv2d(n, HEAT_CHANNELS, 1)
        self.keypoint_offset = nn.Conv2d(n, 2 * HEAT_CHANNELS, 1)
        # Start every cell at a low score (CenterNet's prior), so the focal losses are not
        # swamped by thousands of confident background cells in the first steps.
        for logits in (self.scores, self.keypoint_heat):
            assert logits.bias is not None
            nn.init.constant_(logits.bias, -4.6)

    def forward(self, x: Tensor) -> RawMaps:
        f8 = self.s8(self.s4(self.stem(x)))
        f16 = self.s16(f8)
        f32 = self.s32(f16)
        p16 = self.fuse16(self.lateral16(f16) + _upsample(self.lateral32(f32), f16))
        p8 = self.fuse8(self.lateral8(f8) + _upsample(p16, f8))
        h = self.head(p8)
        k = self.keypoint_head(p8)
        return RawMaps(
            self.scores(h),
            self.box(h),
            self.keypoints(h),
            self.visibility(h),
            self.keypoint_heat(k),
            self.keypoint_offset(k),
        )


def _upsample(x: Tensor, like: Tensor) -> Tensor:
    return functional.interpolate(x, size=like.shape[-2:], mode="nearest")


def cell_centres(height: int, width: int) -> tuple[Tensor, Tensor]:
    """(c_x, c_y) of every cell of a (height, width) grid, in stride units, each (1, H, W)."""
    ys = torch.arange(height, dtype=torch.float32) + 0.5
    xs = torch.arange(width, dtype=torch.float32) + 0.5
    cy, cx = torch.meshgrid(ys, xs, indexing="ij")
    return cx[None], cy[None]


@dataclass(frozen=True)
class KeypointRefinement:
    """How the exported graph snaps regressed keypoints to heat peaks (module docstring)."""

    candidates: int = 24
    """Peaks kept per heat channel and image (top-k after the 3 x 3 peak test)."""
    cells: int = 64
    """The best-scoring cells (after the peak test) whose keypoints are refined. A frame holds a
    handful of objects; refining all 4800 cells cost 40 % of the model's time on one core."""
    min_peak: float = 0.2
    gate_fraction: float = 0.4
    gate_min_px: float = 4.0
    min_object_px: float = 16.0


DEFAULT_REFINEMENT = KeypointRefinement()

_FAR = 1e12  # a squared distance that no real candidate has; ONNX Runtime has no cheap inf


class ExportedPoseNet(nn.Module):
    """``PoseNet`` with its decoding, for ONNX: (B, 3, H, W) RGB / 255 -> (B, 4+nc+3k, A).

    ``refinement`` None exports the keypoints as regressed, without the heat-map snap.
    """

    def __init__(
        self,
        net: PoseNet,
        height: int,
        width: int,
        refinement: KeypointRefinement | None = DEFAULT_REFINEMENT,
    ) -> None:
        super().__init__()
        if height % 32 or width % 32:
            raise ValueError(f"input {height}x{width}: both sides must be multiples of 32")
        self.net = net
        self.refinement = refinement
        cx, cy = cell_centres(height // STRIDE, width // STRIDE)
        # A Python int, not the traced shape: ONNX export must not branch on a tensor.
        self.cell_count = (height // STRIDE) * (width // STRIDE)
        self.register_buffer("cx", cx)
        self.register_buffer("cy", cy)

    def forward(self, images: Tensor) -> Tensor:
        maps = self.net(images)
        raw_scores = torch.sigmoid(maps.scores)
        peaks = functional.max_pool2d(raw_scores, 3, stride=1, padding=1)
        scores = raw_scores * (raw_scores >= peaks).to(raw_scores.dtype)
        s = float(STRIDE)
        box = maps.box
        centre_x = ((self.cx + box[:, 0]) * s).flatten(1)
        centre_y = ((self.cy + box[:, 1]) * s).flatten(1)
        size = (torch.exp(box[:, 2:4].clamp(max=8.0)) * s).flatten(2)
        parts = [centre_x, centre_y, size[:, 0], size[:, 1]]
        parts += [scores[:, c].flatten(1) for c in range(CLASS_COUNT)]
        kp = maps.keypoints
        vis = torch.sigmoid(maps.visibility).flatten(2)
        regressed = [
            (
                ((self.cx + kp[:, 2 * m]) * s).flatten(1),
                ((self.cy + kp[:, 2 * m + 1]) * s).flatten(1),
            )
            for m in range(KEYPOINTS)
        ]
        if self.refinement is not None:
            best = torch.maximum(scores[:, CRANE], scores[:, DOOR]).flatten(1)
            cells = best.topk(min(self.refinement.cells, self.cell_count), dim=1).indices
            longer = torch.gather(torch.maximum(size[:, 0], size[:, 1]), 1, cells)
            is_crane = torch.gather(
                raw_scores[:, CRANE].flatten(1) >= raw_scores[:, DOOR].flatten(1), 1, cells
            )
            chosen = [(torch.gather(x, 1, cells), torch.gather(y, 1, cells)) for x, y in regressed]
            snapped = self._snapped(maps, chosen, longer, is_crane, self.refinement)
            regressed = [
                (x.scatter(1, cells, sx), y.scatter(1, cells, sy))
                for (x, y), (sx, sy) in zip(regressed, snapped, strict=True)
            ]
        for m, (x, y) in enumerate(regressed):
            parts += [x, y, vis[:, m]]
        return torch.stack(parts, dim=1)

    def _snapped(
        self,
        maps: RawMaps,
        regressed: list[tuple[Tensor, Tensor]],
        longer: Tensor,
        is_crane: Tensor,
        refinement: KeypointRefinement,
    ) -> list[tuple[Tensor, Tensor]]:
        peak_x, peak_y, peak_score = _heat_peaks(maps, refinement.candidates)
        gate = torch.clamp(longer * refinement.gate_fraction, min=refinement.gate_min_px)
        large = longer >= refinement.min_object_px
        result = []
        for m, (x, y) in enumerate(regressed):
            options = []
            for cls in (CRANE, DOOR):
                channel = HEAT_CHANNEL_OF_SLOT[cls][m]
                if channel is None:
                    options.append((x, y))
                    continue
                options.append(
                    _nearest_peak(
                        x,
                        y,
                        peak_x[:, channel],
                        peak_y[:, channel],
                        peak_score[:, channel],
                        gate,
                        large,
                        refinement.min_peak,
                    )
                )
            (crane_x, crane_y), (door_x, door_y) = options
            result.append(
                (torch.where(is_crane, crane_x, door_x), torch.where(is_crane, crane_y, door_y))
            )
        return result


def _heat_peaks(maps: RawMaps, candidates: int) -> tuple[Tensor, Tensor, Tensor]:
    """The ``candidates`` best local maxima of each heat channel: x, y (px), score, (B, C, N)."""
    heat = torch.sigmoid(maps.keypoint_heat)
    heat = heat * (heat >= functional.max_pool2d(heat, 3, stride=1, padding=1)).to(heat.dtype)
    width = heat.shape[-1]
    score, index = heat.flatten(2).topk(candidates, dim=2)
    offset = maps.keypoint_offset.flatten(2)
    offset_x = torch.gather(offset[:, 0::2], 2, index)
    offset_y = torch.gather(offset[:, 1::2], 2, index)
    column = (index % width).to(heat.dtype)
    row = torch.div(index, width, rounding_mode="floor").to(heat.dtype)
    s = float(STRIDE)
    return (column + 0.5 + offset_x) * s, (row + 0.5 + offset_y) * s, score


def _nearest_peak(
    x: Tensor,
    y: Tensor,
    peak_x: Tensor,
    peak_y: Tensor,
    peak_score: Tensor,
    gate: Tensor,
    large: Tensor,
    min_peak: float,
) -> tuple[Tensor, Tensor]:
    """Each cell's keypoint (x, y: (B, M)) moved to its nearest admissible peak ((B, N))."""
    d2 = (x[:, :, None] - peak_x[:, None, :]) ** 2 + (y[:, :, None] - peak_y[:, None, :]) ** 2
    admissible = (peak_score[:, None, :] >= min_peak) & (d2 <= (gate * gate)[:, :, None])
    d2 = torch.where(admissible, d2, torch.full_like(d2, _FAR))
    best, which = d2.min(dim=2)
    use = large & (best < _FAR / 2)
    return (
        torch.where(use, torch.gather(peak_x, 1, which), x),
        torch.where(use, torch.gather(peak_y, 1, which), y),
    )
