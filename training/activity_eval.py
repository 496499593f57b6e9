"""Scoring an exported activity classifier on clips, through ONNX Runtime as the pipeline runs it.

The same centre window the pipeline cuts (``workers.clips.centre_window``), the same
symmetries (``workers.clip_symmetries.DEFAULT_SYMMETRIES`` unless told), the same fusion of views
(``workers.activity.fuse``: the mean probability), the same accuracy tables as training's
(``training.activity_train.score``), so the figures in a model card are the shipped file's.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from training.activity_data import ClipSet
from training.activity_train import ActivityEvaluation, score
from workers.activity import OnnxActivityClassifier
from workers.clip_symmetries import DEFAULT_SYMMETRIES
from workers.clips import centre_window


def evaluate_onnx(
    model: Path,
    clips: ClipSet,
    batch: int = 32,
    symmetries: Sequence[str] = DEFAULT_SYMMETRIES,
) -> ActivityEvaluation:
    classifier = OnnxActivityClassifier(Path(model), symmetries=symmetries)
    rows = []
    for first in range(0, len(clips), batch):
        windows = [centre_window(c) for c in clips.crops[first : first + batch]]
        rows.append(classifier.probabilities(windows)[0])
    probabilities = np.concatenate(rows) if rows else np.zeros((0, 3))
    return score(probabilities, clips.records)
