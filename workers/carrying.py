"""What the cameras see a crane carry: the carry classifier and the witness that fuses it.

The reach-in rule (``workers.pipeline``) decides a handling no camera saw by the crane's load,
and the store's idea of the load is only as good as the primitives before it: one missed
grasp makes every later reach-in of that crane the wrong way round. A crane's crop shows its
load while the hoist is up (a piece in the tongs, tongs closed round it), so the cameras can
say what it carries on its way to a stand and on its way from one, whatever the store says.

``OnnxCarryClassifier(path).probabilities(crops)`` gives, per crane crop (the pipeline's own
``workers.clips`` crops, ``CLIP_SIZE`` px at ``SIDE_FACTOR``), the probability that the crane
carries a workpiece (``models/carry.onnx``, trained by ``forgetrace train carry``).

``CarryWitness`` keeps each crane's recent sightings and answers "was it carrying just before
this instant" (``before``) and "just after" (``after``): the mean log-odds over the ``window``
nearest time steps that saw the crane on that side, no further than ``horizon_s`` away (all
views of one step count, so two cameras that agree weigh more than one), and a verdict only
when that mean is at least ``sure_log_odds`` either way. One crop is wrong about one time in
20 on the held-out days; the witness was right in every verdict it gave (``models/carry.md``).

Pure but for reading the model.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from workers.clips import CLIP_SIZE, SIDE_FACTOR
from workers.onnx_models import open_classifier

WINDOW_STEPS = 3
HORIZON_S = 30.0
SURE_LOG_ODDS = 2.0
"""A mean log-odds of 2 is a probability of 0.88 per sighting, on average."""
_CLIP = 0.02
"""Probabilities are clipped to [_CLIP, 1 - _CLIP] (log-odds within +-3.9) so that one crop
the classifier is certain of, and wrong about, cannot outvote three that are sure."""
KEPT_SIGHTINGS = 600


class CarryModelError(RuntimeError):
    """A carry classifier file that cannot be used; names the file."""


class OnnxCarryClassifier:
    def __init__(self, path: Path, threads: int = 1) -> None:
        self.session, meta = open_classifier(
            path, threads, "carry", "forgetrace_carry", CarryModelError
        )
        try:
            self.size = int(meta["size"])
            side_factor = float(meta["side_factor"])
        except (KeyError, TypeError, ValueError) as exc:
            raise CarryModelError(f"{path}: forgetrace_carry metadata without {exc}") from exc
        if self.size != CLIP_SIZE or not math.isclose(side_factor, SIDE_FACTOR):
            raise CarryModelError(
                f"{path}: crops of {self.size} px at {side_factor:g} x the box; the pipeline "
                f"cuts {CLIP_SIZE} px at {SIDE_FACTOR:g} x"
            )
        self.path = Path(path)

    def probabilities(self, crops: Sequence[NDArray[np.uint8]]) -> NDArray[np.float64]:
        """Per (S, S, 3) RGB crop, the probability that its crane carries a workpiece."""
        if not crops:
            return np.zeros(0, dtype=np.float64)
        for k, image in enumerate(crops):
            if image.shape != (self.size, self.size, 3) or image.dtype != np.uint8:
                raise ValueError(
                    f"crop {k}: shape {image.shape} {image.dtype}, expected "
                    f"({self.size}, {self.size}, 3) uint8"
                )
        batch = np.stack(crops).astype(np.float32).transpose(0, 3, 1, 2) / 255.0
        (carrying,) = self.session.run(None, {"crops": batch})
        return np.asarray(carrying, dtype=np.float64).reshape(len(crops))


def log_odds(probability: float) -> float:
    p = min(max(probability, _CLIP), 1.0 - _CLIP)
    return math.log(p / (1.0 - p))


@dataclass(frozen=True)
class Sighting:
    time: datetime
    camera: str
    probability: float


def verdict(sightings: Sequence[Sighting], sure_log_odds: float = SURE_LOG_ODDS) -> bool | None:
    """Carrying (True), empty (False), or None when the sightings' mean log-odds is not sure."""
    if not sightings:
        return None
    mean = sum(log_odds(s.probability) for s in sightings) / len(sightings)
    if mean >= sure_log_odds:
        return True
    if mean <= -sure_log_odds:
        return False
    return None


def implied_handling(before: bool, after: bool) -> str:
    """What a stand did, by what its crane carried as it came and as it left."""
    if before == after:
        return "none"
    return "grasp" if after else "release"


@dataclass
class CarryWitness:
    """Each crane's recent carry sightings (module docstring)."""

    window: int = WINDOW_STEPS
    horizon_s: float = HORIZON_S
    sure_log_odds: float = SURE_LOG_ODDS

    def __post_init__(self) -> None:
        if self.window < 1:
            raise ValueError(f"a verdict needs at least one step, got window {self.window}")
        self._seen: dict[str, deque[Sighting]] = {}

    def add(self, crane: str, sighting: Sighting) -> None:
        seen = self._seen.setdefault(crane, deque(maxlen=KEPT_SIGHTINGS))
        if seen and sighting.time < seen[-1].time:
            raise ValueError(f"{crane}: sighting at {sighting.time} before the latest one")
        seen.append(sighting)

    def before(self, crane: str, instant: datetime) -> bool | None:
        """What the crane carried in its last ``window`` sighted steps before ``instant``."""
        seen = list(self._seen.get(crane, ()))
        end = bisect.bisect_left([s.time for s in seen], instant)
        earliest = instant - timedelta(seconds=self.horizon_s)
        side = [s for s in seen[:end] if s.time >= earliest]
        return self._verdict(side[::-1])

    def after(self, crane: str, instant: datetime) -> bool | None:
        """What the crane carried in its first ``window`` sighted steps after ``instant``; None
        also until that many steps have seen it."""
        seen = list(self._seen.get(crane, ()))
        start = bisect.bisect_right([s.time for s in seen], instant)
        latest = instant + timedelta(seconds=self.horizon_s)
        side = [s for s in seen[start:] if s.time <= latest]
        return self._verdict(side)

    def _verdict(self, nearest_first: Sequence[Sighting]) -> bool | None:
        steps: list[datetime] = []
        kept: list[Sighting] = []
        for sighting in nearest_first:
            if sighting.time not in steps:
                if len(steps) == self.window:
                    break
                steps.append(sighting.time)
            kept.append(sighting)
        if len(steps) < self.window:
            return None
        return verdict(kept, self.sure_log_odds)
