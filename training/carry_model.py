"""The carry classifier: one crane crop in, the probability that the crane carries a workpiece.

A small plain CNN, four stages of two 3 x 3 convolutions (batch norm, ReLU) and a 2 x 2 max
pool, 16-32-64-64 channels, global average pooling and one logit: 146,353 parameters. One crop
is enough to see a piece in the tongs most of the time; the witness that uses it fuses several
crops and views (``workers.carrying``), so the network itself stays small enough to run on
every crane crop the pipeline cuts.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from workers.clips import CLIP_SIZE


@dataclass(frozen=True)
class CarryNetConfig:
    size: int = CLIP_SIZE
    widths: tuple[int, ...] = (16, 32, 64, 64)


def _stage(inputs: int, outputs: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(inputs, outputs, 3, padding=1, bias=False),
        nn.BatchNorm2d(outputs),
        nn.ReLU(inplace=True),
        nn.Conv2d(outputs, outputs, 3, padding=1, bias=False),
        nn.BatchNorm2d(outputs),
        nn.ReLU(inplace=True),
        nn.MaxPool2d(2),
    )


class CarryNet(nn.Module):
    def __init__(self, config: CarryNetConfig | None = None) -> None:
        super().__init__()
        self.config = config or CarryNetConfig()
        stages = []
        inputs = 3
        for width in self.config.widths:
            stages.append(_stage(inputs, width))
            inputs = width
        self.features = nn.Sequential(*stages)
        self.head = nn.Linear(inputs, 1)

    def forward(self, crops: torch.Tensor) -> torch.Tensor:
        """(N, 3, S, S) RGB in [0, 1] -> (N,) logits of carrying."""
        pooled = self.features(crops).mean(dim=(2, 3))
        logits: torch.Tensor = self.head(pooled).squeeze(1)
        return logits


class ExportedCarryNet(nn.Module):
    """What the ONNX file holds: probabilities instead of logits."""

    def __init__(self, net: CarryNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, crops: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.net(crops))
