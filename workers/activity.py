"""Activity classification at inference: the ONNX classifier, view fusion and t_act (eq. 5).

``OnnxActivityClassifier(path).classify(views)`` takes one proposal's view clips (each
``workers.clips.CLIP_FRAMES`` RGB crops of ``CLIP_SIZE`` pixels, one clip per camera that saw the
crane) and returns an ``ActivityDecision``: the primitive, its confidence, and each view's
class probabilities. Views are fused by the mean of their probabilities: a camera that sees the
crane 6 px wide is unsure rather than wrong, and averaging lets the closer view decide.

``representative_time(fixes)`` is t_act: the paper refines it "using kernel density estimation
over the equipment trajectory, with the peak density indicating the most likely instant". Here
the density is a Gaussian kernel density over the proposal's 3-D fixes (x, y, z), bandwidth
``KDE_BANDWIDTH_MM`` per axis, evaluated at each fix; its peak among the fixes at the bottom of
the hoist's stroke (within ``BOTTOM_BAND_MM`` of the 10th percentile of z: the lowest fix alone
is the one most likely to be noise) finds the wait at the bottom, and t_act is the time of the
last fix of that wait (the run of consecutive bottom fixes holding the peak). During a grasp or a
release the crane stands while the hoist goes down, waits while the tongs close or open, and
comes back up; the handling is done when the wait ends and the hoist starts up with the piece
or without it. Over all the fixes the density peaks at the top instead, where the crane also
waits before lowering and after lifting: on the twin's true trajectories (122 grasps and
releases of 18 runs, 150 mm of noise added in x and y and 140 mm in z, the localizer's) the
unrestricted peak was a median 17 s off the handling instant, the bottom one 4 s (90 % within
8 s). The peak itself falls anywhere in a wait of 5-11 s; the twin's truth puts every handling
of its validation days at the last second of the wait (77 grasps and releases, seeds 1001, 1003,
1004), and where the crane was seen throughout, the wait's last fix was 1-2 s after it in each
of 9 stands, where the peak was 0-10 s before it (an ad hoc replay of those days' telemetry;
``models/activity.md``). Ties go to the earliest fix. Pure numpy; no I/O but reading the model.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from backend.domain.events import CranePosition
from workers.clip_symmetries import DEFAULT_SYMMETRIES, SYMMETRIES
from workers.clips import CLIP_FRAMES, CLIP_SIZE
from workers.onnx_models import open_classifier

LABELS = ("grasp", "release", "none")
_SWAPPED = tuple(LABELS.index(label) for label in ("release", "grasp", "none"))
KDE_BANDWIDTH_MM = 150.0
"""Of the t_act density: about the multi-view localization's error, so noise in the fixes
does not split one dwell into several peaks, and well under a hoist stroke (1-1.5 m)."""
BOTTOM_BAND_MM = 300.0


class ActivityModelError(RuntimeError):
    """A classifier file that cannot be used; names the file."""


@dataclass(frozen=True)
class ActivityDecision:
    activity: str
    confidence: float
    """The fused probability of ``activity``."""
    probabilities: dict[str, float]
    """Fused, per primitive."""
    views: tuple[dict[str, float], ...]
    """Per view clip, in the order given."""


class OnnxActivityClassifier:
    def __init__(
        self, path: Path, threads: int = 1, symmetries: Sequence[str] = DEFAULT_SYMMETRIES
    ) -> None:
        unknown = sorted(set(symmetries) - set(SYMMETRIES))
        if unknown:
            raise ValueError(f"unknown symmetry {unknown}; use {', '.join(SYMMETRIES)}")
        self.symmetries = tuple(s for s in SYMMETRIES if s in symmetries)
        mirrors = (False, True) if "mirror" in self.symmetries else (False,)
        reversals = (False, True) if "reverse" in self.symmetries else (False,)
        self._turns = [(m, r) for m in mirrors for r in reversals if m or r]
        """(mirrored, reversed) of each turned copy classified beside the clip itself."""
        self.session, meta = open_classifier(
            path, threads, "activity", "forgetrace_activity", ActivityModelError
        )
        self.labels: tuple[str, ...] = tuple(meta["labels"])
        self.frames = int(meta["frames"])
        self.size = int(meta["size"])
        if set(self.labels) != set(LABELS):
            raise ActivityModelError(f"{path}: labels {self.labels}, expected {LABELS}")
        if (self.frames, self.size) != (CLIP_FRAMES, CLIP_SIZE):
            raise ActivityModelError(
                f"{path}: clips of {self.frames} x {self.size} px; the pipeline cuts "
                f"{CLIP_FRAMES} x {CLIP_SIZE} px"
            )
        self.path = Path(path)

    def probabilities(
        self, views: Sequence[NDArray[np.uint8]]
    ) -> tuple[NDArray[np.float64], NDArray[np.float32]]:
        """Per view clip (T, S, S, 3) RGB: class probabilities (V, 3) in ``LABELS`` order, their
        mean over the classifier's symmetries, and the attention maps (V, T', H', W') of the
        clips as given."""
        for k, clip in enumerate(views):
            if clip.shape != (self.frames, self.size, self.size, 3) or clip.dtype != np.uint8:
                raise ValueError(
                    f"view {k}: clip of shape {clip.shape} {clip.dtype}, expected "
                    f"({self.frames}, {self.size}, {self.size}, 3) uint8"
                )
        batch = np.stack(views).astype(np.float32).transpose(0, 4, 1, 2, 3) / 255.0
        order = [self.labels.index(label) for label in LABELS]
        probabilities, attention = self.session.run(None, {"clips": batch})
        mean = np.asarray(probabilities, dtype=np.float64)[:, order]
        for mirrored, reversed_ in self._turns:
            turned = batch[:, :, :, :, ::-1] if mirrored else batch  # (V, C, T, H, W)
            turned = turned[:, :, ::-1] if reversed_ else turned
            (more,) = self.session.run(["probabilities"], {"clips": np.ascontiguousarray(turned)})
            more = np.asarray(more, dtype=np.float64)[:, order]
            mean += more[:, list(_SWAPPED)] if reversed_ else more
        return mean / (1 + len(self._turns)), np.asarray(attention)

    def classify(self, views: Sequence[NDArray[np.uint8]]) -> ActivityDecision:
        if not views:
            raise ValueError("a proposal needs at least one view clip to classify")
        per_view, _ = self.probabilities(views)
        return fuse(per_view)


def fuse(per_view: NDArray[np.float64]) -> ActivityDecision:
    """The decision of (V, 3) view probabilities: their mean, its best primitive."""
    fused = per_view.mean(axis=0)
    best = int(np.argmax(fused))
    return ActivityDecision(
        activity=LABELS[best],
        confidence=float(fused[best]),
        probabilities={label: float(p) for label, p in zip(LABELS, fused, strict=True)},
        views=tuple(
            {label: float(p) for label, p in zip(LABELS, row, strict=True)} for row in per_view
        ),
    )


def representative_time(
    fixes: Sequence[CranePosition],
    bandwidth_mm: float = KDE_BANDWIDTH_MM,
    bottom_band_mm: float = BOTTOM_BAND_MM,
) -> datetime:
    """t_act of a proposal's fixes (module docstring)."""
    if not fixes:
        raise ValueError("a proposal without fixes has no representative time")
    points = np.array([(f.x, f.y, f.z) for f in fixes], dtype=np.float64)
    if not np.isfinite(points).all():
        raise ValueError("a fix has a non-finite coordinate")
    differences = (points[:, None, :] - points[None, :, :]) / bandwidth_mm
    density = np.exp(-0.5 * (differences**2).sum(axis=2)).sum(axis=1)
    bottom = points[:, 2] <= np.percentile(points[:, 2], 10) + bottom_band_mm
    density[~bottom] = -1.0
    end = int(np.argmax(density))
    while end + 1 < len(fixes) and bottom[end + 1]:
        end += 1  # to the end of the wait the peak lies in
    return fixes[end].time
