"""Writing a trained network as the ONNX file the workers read; the schedule it was trained on.

The pose model, the activity classifier and the carry classifier are exported the same way:
the TorchScript exporter at opset 17 with a dynamic batch axis, then each piece of layout the
inference side needs (``workers.onnx_models``, ``workers.pose``) stored as JSON under its own
metadata key, so a file says how to read it. All three train with a linear warm-up and a
cosine decay to a floor (``warmup_cosine``).
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import onnx
import torch
from torch import nn


def write_onnx(
    module: nn.Module,
    example: torch.Tensor,
    path: Path,
    input_name: str,
    output_names: Sequence[str],
    metadata: Mapping[str, Any],
) -> None:
    """Write ``module`` (in eval mode) to ``path``, batch dynamic on its input and every output,
    with each ``metadata`` value as JSON under its key."""
    path.parent.mkdir(parents=True, exist_ok=True)
    batch = {name: {0: "batch"} for name in (input_name, *output_names)}
    with torch.no_grad(), warnings.catch_warnings():
        # The TorchScript exporter warns that it is deprecated; the dynamo one needs
        # onnxscript, which this project does not carry. The graph is checked by loading it.
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            module.eval(),
            (example,),
            str(path),
            input_names=[input_name],
            output_names=list(output_names),
            dynamic_axes=batch,
            opset_version=17,
            dynamo=False,
        )
    model = onnx.load(str(path))
    for key, value in metadata.items():
        entry = model.metadata_props.add()
        entry.key = key
        entry.value = json.dumps(value)
    onnx.save(model, str(path))


def warmup_cosine(step: int, total: int, peak: float, warmup_steps: int, floor: float) -> float:
    """The learning rate at ``step`` of ``total``: linear up to ``peak`` over ``warmup_steps``,
    then a cosine down to ``floor`` times ``peak``."""
    if step < warmup_steps:
        return peak * (step + 1) / warmup_steps
    progress = (step - warmup_steps) / max(1, total - warmup_steps)
    return peak * (floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * progress)))
