"""The activity classifier: an R(2+1)D network with the paper's spatiotemporal attention (KPGA).

Paper section 3.2.2 and Table 7, scaled down to train on a 2-core machine in minutes:

- input: a view clip of ``workers.clips.CLIP_FRAMES`` (16) crops of 64 x 64 RGB, (B, 3, T, H, W)
  (the paper: 20 frames of 256 x 256);
- stem: a (2+1)D convolution (1 x 7 x 7, stride 1 x 2 x 2, then 3 x 1 x 1) and a 1 x 2 x 2 max
  pool, to 16 x 16 (the paper: 3 x 7 x 7 conv, 64, and a 2 x 2 max pool);
- four stages of residual (2+1)D blocks (each: 1 x 3 x 3 conv, 3 x 1 x 1 conv, twice), widths
  ``ActivityNetConfig.widths`` (16, 32, 64, 128: the paper's 64, 128, 256, 512 over 4), one
  block per stage (the paper's ResNet-34 has 3, 4, 6, 3), the last three halving time and space;
- global average pooling and a linear layer to the three primitives (grasp, release, none).

``variant`` picks what sits after the first stage (T' = 16, 16 x 16 features):

- ``plain``: nothing;
- ``nst``: the spatial and temporal attention of eqs. 7-10 (after Li et al.'s NST):
  A_S = sigmoid(conv(pool(F))) per frame, pool being the channel mean and maximum and conv a
  1 x 7 x 7 convolution; A_T = sigmoid(fc(pool(A_S))), the spatial mean of each frame's map
  through a T' x T' linear layer; F_out = F * (A_S x A_T);
- ``kpga``: the same attention, trained with the SSIM loss between A_S and the keypoint heat map
  (eq. 11; ``ssim_loss``). The network is the same as ``nst``; only the loss differs.

``ActivityNet(x)`` returns the logits and the attention maps (A_S, A_T) for the loss;
``ExportedActivityNet`` is what goes to ONNX: class probabilities and A_ST, the map the
evidence view can show over the crops.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor, nn
from torch.nn import functional

from workers.clips import CLIP_FRAMES, CLIP_SIZE

Variant = Literal["plain", "nst", "kpga"]
VARIANTS: tuple[Variant, ...] = ("plain", "nst", "kpga")
CLASS_COUNT = 3


def _bn_relu(channels: int) -> nn.Sequential:
    return nn.Sequential(nn.BatchNorm3d(channels), nn.ReLU(inplace=True))


class _Conv2Plus1D(nn.Module):
    """A spatial 1 x 3 x 3 then a temporal 3 x 1 x 1 convolution (R(2+1)D's factorisation)."""

    def __init__(self, cin: int, cout: int, stride: tuple[int, int, int] = (1, 1, 1)) -> None:
        super().__init__()
        st, ss, _ = stride
        self.spatial = nn.Conv3d(cin, cout, (1, 3, 3), (1, ss, ss), (0, 1, 1), bias=False)
        self.between = _bn_relu(cout)
        self.temporal = nn.Conv3d(cout, cout, (3, 1, 1), (st, 1, 1), (1, 0, 0), bias=False)

    def forward(self, x: Tensor) -> Tensor:
        out: Tensor = self.temporal(self.between(self.spatial(x)))
        return out


class _Block(nn.Module):
    def __init__(self, cin: int, cout: int, stride: tuple[int, int, int]) -> None:
        super().__init__()
        self.first = _Conv2Plus1D(cin, cout, stride)
        self.first_norm = _bn_relu(cout)
        self.second = _Conv2Plus1D(cout, cout)
        self.second_norm = nn.BatchNorm3d(cout)
        self.shortcut: nn.Module = nn.Identity()
        if cin != cout or stride != (1, 1, 1):
            self.shortcut = nn.Sequential(
                nn.Conv3d(cin, cout, 1, stride, bias=False), nn.BatchNorm3d(cout)
            )

    def forward(self, x: Tensor) -> Tensor:
        y = self.second_norm(self.second(self.first_norm(self.first(x))))
        return functional.relu(y + self.shortcut(x))


class SpatioTemporalAttention(nn.Module):
    """Eqs. 7-10 on (B, C, T, H, W) features of ``frames`` time steps."""

    def __init__(self, frames: int) -> None:
        super().__init__()
        self.spatial = nn.Conv3d(2, 1, (1, 7, 7), padding=(0, 3, 3))
        self.temporal = nn.Linear(frames, frames)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        pooled = torch.cat([x.mean(dim=1, keepdim=True), x.amax(dim=1, keepdim=True)], dim=1)
        a_s = torch.sigmoid(self.spatial(pooled))[:, 0]  # (B, T, H, W)
        a_t = torch.sigmoid(self.temporal(a_s.mean(dim=(2, 3))))  # (B, T)
        a_st = a_s * a_t[:, :, None, None]
        return x * a_st[:, None], a_s, a_t


@dataclass(frozen=True)
class ActivityNetConfig:
    variant: Variant = "kpga"
    widths: tuple[int, int, int, int] = (16, 32, 64, 128)
    stem: int = 16
    frames: int = CLIP_FRAMES
    size: int = CLIP_SIZE

    @property
    def attention_size(self) -> int:
        """H' = W' of the attention maps: the input over the stem's 4."""
        return self.size // 4


@dataclass(frozen=True)
class ActivityOutput:
    logits: Tensor
    """(B, 3)"""
    spatial: Tensor | None
    """A_S (B, T', H', W'); None for ``plain``."""
    temporal: Tensor | None
    """A_T (B, T'); None for ``plain``."""


class ActivityNet(nn.Module):
    def __init__(self, config: ActivityNetConfig | None = None) -> None:
        super().__init__()
        self.config = config or ActivityNetConfig()
        c = self.config
        if c.variant not in VARIANTS:
            raise ValueError(f"unknown variant {c.variant!r}; use one of {', '.join(VARIANTS)}")
        if c.size % 32:
            raise ValueError(f"clip size {c.size}: must be a multiple of 32")
        self.stem = nn.Sequential(
            nn.Conv3d(3, c.stem, (1, 7, 7), (1, 2, 2), (0, 3, 3), bias=False),
            _bn_relu(c.stem),
            nn.Conv3d(c.stem, c.stem, (3, 1, 1), padding=(1, 0, 0), bias=False),
            _bn_relu(c.stem),
            nn.MaxPool3d((1, 2, 2)),
        )
        w = c.widths
        self.stage1 = _Block(c.stem, w[0], (1, 1, 1))
        self.attention = SpatioTemporalAttention(c.frames) if c.variant != "plain" else None
        self.stage2 = _Block(w[0], w[1], (2, 2, 2))
        self.stage3 = _Block(w[1], w[2], (2, 2, 2))
        self.stage4 = _Block(w[2], w[3], (1, 2, 2))
        self.classify = nn.Linear(w[3], CLASS_COUNT)

    def forward(self, clips: Tensor) -> ActivityOutput:
        x = self.stage1(self.stem(clips))
        spatial = temporal = None
        if self.attention is not None:
            x, spatial, temporal = self.attention(x)
        x = self.stage4(self.stage3(self.stage2(x)))
        return ActivityOutput(self.classify(x.mean(dim=(2, 3, 4))), spatial, temporal)


class ExportedActivityNet(nn.Module):
    """For ONNX: (B, 3, T, H, W) RGB / 255 -> probabilities (B, 3), A_ST (B, T', H', W')."""

    def __init__(self, net: ActivityNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, clips: Tensor) -> tuple[Tensor, Tensor]:
        out = self.net(clips)
        probabilities = torch.softmax(out.logits, dim=1)
        if out.spatial is None or out.temporal is None:
            c = self.net.config
            side = c.attention_size
            attention = torch.ones(clips.shape[0], c.frames, side, side, dtype=clips.dtype)
        else:
            attention = out.spatial * out.temporal[:, :, None, None]
        return probabilities, attention


def _gaussian_window(size: int, sigma: float) -> Tensor:
    coords = torch.arange(size, dtype=torch.float32) - (size - 1) / 2
    g = torch.exp(-(coords**2) / (2 * sigma * sigma))
    g = g / g.sum()
    return (g[:, None] * g[None, :])[None, None]


SSIM_WINDOW = 7
SSIM_SIGMA = 1.5
SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2


def ssim(a: Tensor, b: Tensor) -> Tensor:
    """Mean structural similarity (Wang et al. 2004) of two (N, H, W) maps with values in [0, 1].

    A Gaussian window of ``SSIM_WINDOW`` px, sigma ``SSIM_SIGMA`` (the original's 11 px window
    is most of a 16 px map), constants for a data range of 1, 'valid' windows only.
    """
    window = _gaussian_window(SSIM_WINDOW, SSIM_SIGMA).to(a.dtype)
    x, y = a[:, None], b[:, None]
    mu_x = functional.conv2d(x, window)
    mu_y = functional.conv2d(y, window)
    var_x = functional.conv2d(x * x, window) - mu_x**2
    var_y = functional.conv2d(y * y, window) - mu_y**2
    cov = functional.conv2d(x * y, window) - mu_x * mu_y
    numerator = (2 * mu_x * mu_y + SSIM_C1) * (2 * cov + SSIM_C2)
    denominator = (mu_x**2 + mu_y**2 + SSIM_C1) * (var_x + var_y + SSIM_C2)
    return (numerator / denominator).mean()


def ssim_loss(spatial: Tensor, heatmap: Tensor) -> Tensor:
    """1 - SSIM between A_S (B, T', H', W') and the keypoint heat map at the same size."""
    b, t, h, w = spatial.shape
    return 1.0 - ssim(spatial.reshape(b * t, h, w), heatmap.reshape(b * t, h, w))


def heatmap_at(heatmap: Tensor, frames: int, side: int) -> Tensor:
    """(B, T, S, S) crop-sized heat maps pooled to the attention's (B, T', side, side), peak 1."""
    pooled = functional.adaptive_avg_pool3d(heatmap[:, None], (frames, side, side))[:, 0]
    peak = pooled.amax(dim=(2, 3), keepdim=True).clamp(min=1e-6)
    return pooled / peak
