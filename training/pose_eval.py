"""``forgetrace train pose-eval``: the pose model's Table 3 on twin runs it never saw.

    forgetrace train pose-eval --model M.onnx RUN... [--every-nth N] [--conf C]
        [--boxes projected|visible] [--json]

``evaluate_pose`` runs the real inference (``workers.pose.OnnxPoseEstimator``) over every ``ok``
frame of every camera of each run (a ``dropped`` frame is black and a ``frozen`` one repeats an
older image under a newer frame's ground truth, so neither measures the model), every
``every_nth`` frame if asked, and scores it against the twin's 2-D ground truth with
``training.pose_metrics``: per class box and keypoint mAP@0.5 and box precision and recall at
``conf_threshold``, and box recall at any score by object size (the ceiling of the box AP, and
which objects hold it down). The estimator runs at ``detection_threshold`` (0.001, as Ultralytics'
``val``): AP ranks every detection, and a higher threshold would cut the precision-recall curve
short. The runs must come from seeds outside the training set (``training.pose_runs``:
``EVALUATION_SEED``); nothing here can check that, so the report names the runs. Crane boxes
are scored against the projection of the whole gripper assembly, or with ``boxes="visible"``
against the part each frame shows (``sim.annotate.Annotation.labelled_box``).

The table prints the paper's per-class mAP@0.5 beside ours (``PAPER_MAP50``). Exit codes: 0 on
success, 2 for a run or model that cannot be read (the message on stderr names the file), 1 when
inference itself fails.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import cv2

from backend.cli.common import fail
from sim.annotate import BoxKind
from sim.recording import RecordedFrame, RecordingError, read_run
from training.pose_metrics import (
    IOU_THRESHOLD,
    OKS_THRESHOLD,
    ClassMetrics,
    FrameTruth,
    PoseMetrics,
)
from workers.detections import CRANE
from workers.pose import (
    OnnxPoseEstimator,
    PoseEstimator,
    PoseEstimatorConfig,
    PoseInferenceError,
    PoseModelError,
)

PAPER_MAP50: Final[dict[str, float]] = {"crane": 0.988, "door": 0.995}
"""The paper's Table 3: mAP@0.5 per class."""
DEFAULT_CONF_THRESHOLD: Final = 0.25
"""Precision and recall are read here: the estimator's default operating point."""
DEFAULT_DETECTION_THRESHOLD: Final = 0.001
DEFAULT_MAX_DETECTIONS: Final = 300
"""Ultralytics' ``val`` keeps up to 300 per image, so AP is not cut by the per-frame cap."""
EXIT_OK: Final = 0
EXIT_FAILED: Final = 1
EXIT_BAD_INPUT: Final = 2


@dataclass(frozen=True)
class PoseEvaluation:
    """Table 3 for one model over some runs, with what it was measured on."""

    model: Path
    runs: tuple[Path, ...]
    every_nth: int
    conf_threshold: float
    detection_threshold: float
    boxes: BoxKind
    """Which crane boxes the model was scored against (``sim.annotate.BoxKind``)."""
    frames: int
    """Frames scored (``ok``, every ``every_nth``)."""
    skipped_frames: dict[str, int]
    """Sampled frames left out, by status."""
    classes: tuple[ClassMetrics, ...]
    """One per class, crane first."""
    seconds: float

    def of_class(self, name: str) -> ClassMetrics:
        return next(c for c in self.classes if c.name == name)

    def to_json(self) -> dict[str, Any]:
        return {
            "model": str(self.model),
            "runs": [str(r) for r in self.runs],
            "every_nth": self.every_nth,
            "conf_threshold": self.conf_threshold,
            "detection_threshold": self.detection_threshold,
            "boxes": self.boxes,
            "iou_threshold": IOU_THRESHOLD,
            "oks_threshold": OKS_THRESHOLD,
            "frames": self.frames,
            "skipped_frames": dict(self.skipped_frames),
            "seconds": round(self.seconds, 3),
            "classes": {c.name: c.to_json() for c in self.classes},
            "paper_map50": dict(PAPER_MAP50),
        }

    def table(self) -> str:
        """Table 3 for people: a row per class, then the crane's keypoint errors."""
        header = ("class", "box P", "box R", "box mAP@0.5", "kpt mAP@0.5", "images", "instances")
        rows = [(*header, "paper mAP@0.5")]
        for c in self.classes:
            paper = PAPER_MAP50.get(c.name)
            rows.append(
                (
                    c.name,
                    _figure(c.precision),
                    _figure(c.recall),
                    _figure(c.box_ap50),
                    _figure(c.keypoint_ap50),
                    str(c.images),
                    str(c.instances),
                    _figure(paper),
                )
            )
        widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
        lines = [
            f"pose model {self.model} on {len(self.runs)} run(s): {self.frames} frames"
            + (f" (every {self.every_nth})" if self.every_nth > 1 else "")
            + "; skipped "
            + ", ".join(f"{n} {status}" for status, n in sorted(self.skipped_frames.items())),
        ]
        for row in rows:
            cells = [row[0].ljust(widths[0])]
            cells += [v.rjust(w) for v, w in zip(row[1:], widths[1:], strict=True)]
            lines.append("  ".join(cells).rstrip())
        lines.append(
            f"P and R at confidence {self.conf_threshold:g}; mAP over detections scored at "
            f"least {self.detection_threshold:g}; matched at box IoU {IOU_THRESHOLD:g}, "
            f"keypoint OKS {OKS_THRESHOLD:g}"
        )
        crane = next((c for c in self.classes if c.class_id == CRANE), None)
        if crane is not None:
            errors = ", ".join(
                f"{e.name} {_pixels(e.median_px)} (n={e.count})" for e in crane.keypoint_errors
            )
            lines.append(f"crane keypoint median error, box-matched detections: {errors}")
        for c in self.classes:
            sizes = ", ".join(
                f"{r.label} {_figure(r.recall)} (n={r.instances})" for r in c.box_recall_by_size
            )
            lines.append(f"{c.name} box recall at any score, by the box's narrow side: {sizes}")
        return "\n".join(lines)


def _figure(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


def _pixels(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f} px"


def load_estimator(
    model: Path,
    detection_threshold: float = DEFAULT_DETECTION_THRESHOLD,
    max_detections: int = DEFAULT_MAX_DETECTIONS,
) -> PoseEstimator:
    """The real estimator for ``model``; ``PoseModelError`` (naming the file) if unusable."""
    config = PoseEstimatorConfig(
        path=model, conf_threshold=detection_threshold, max_detections=max_detections
    )
    return OnnxPoseEstimator(config)


def evaluate_pose(
    model: Path,
    runs: Sequence[Path],
    every_nth: int = 1,
    conf_threshold: float = DEFAULT_CONF_THRESHOLD,
    *,
    detection_threshold: float = DEFAULT_DETECTION_THRESHOLD,
    max_detections: int = DEFAULT_MAX_DETECTIONS,
    estimator: PoseEstimator | None = None,
    progress: Callable[[str], None] | None = None,
    boxes: BoxKind = "projected",
) -> PoseEvaluation:
    """Score ``model`` on the ``ok`` frames of ``runs`` (module docstring).

    ``estimator`` replaces the ONNX model (``model`` is then only named in the report).
    ``progress`` gets a line per camera done. Raises ``sim.recording.RecordingError`` for a run
    that cannot be read and ``workers.pose.PoseModelError`` for a model that cannot be used,
    both naming the file.
    """
    if every_nth < 1:
        raise ValueError(f"every_nth must be at least 1, got {every_nth}")
    # Every run is read before the first frame is scored, so a mistyped run folder fails at
    # once rather than after an hour of inference on the others.
    recordings = [read_run(Path(run)) for run in runs]
    if estimator is None:
        estimator = load_estimator(Path(model), detection_threshold, max_detections)
    metrics = PoseMetrics()
    skipped = {"dropped": 0, "frozen": 0}
    started = time.monotonic()
    for recording in recordings:
        for camera in recording.cameras:
            wanted: dict[int, RecordedFrame] = {}
            for frame in camera.frames[::every_nth]:
                if frame.status == "ok":
                    wanted[frame.index] = frame
                else:
                    skipped[frame.status] = skipped.get(frame.status, 0) + 1
            for index, bgr in camera.images(wanted):
                rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)  # OpenCV decodes BGR; models see RGB
                height, width = rgb.shape[:2]
                truth = FrameTruth.from_annotations(
                    wanted[index].annotations, width, height, boxes=boxes
                )
                metrics.add(estimator.detect(rgb), truth)
            if progress is not None:
                progress(f"{recording.name}/{camera.camera_id}: {len(wanted)} frames scored")
    return PoseEvaluation(
        model=Path(model),
        runs=tuple(Path(r) for r in runs),
        every_nth=every_nth,
        conf_threshold=conf_threshold,
        detection_threshold=detection_threshold,
        boxes=boxes,
        frames=metrics.frames,
        skipped_frames=skipped,
        classes=metrics.summary(conf_threshold),
        seconds=time.monotonic() - started,
    )


# --- command line --------------------------------------------------------------------------------


def command(args: argparse.Namespace) -> int:
    """Run ``pose-eval`` with parsed ``args``; prints the table (or JSON), returns the exit code."""

    def progress(line: str) -> None:
        print(f"forgetrace: pose-eval: {line}", file=sys.stderr, flush=True)

    try:
        evaluation = evaluate_pose(
            args.model,
            args.runs,
            every_nth=args.every_nth,
            # A parser built without add_arguments may lack the optional flags; use defaults.
            conf_threshold=getattr(args, "conf", DEFAULT_CONF_THRESHOLD),
            progress=None if getattr(args, "quiet", False) else progress,
            boxes=getattr(args, "boxes", "projected"),
        )
    except (RecordingError, PoseModelError) as exc:
        return fail(str(exc))
    except PoseInferenceError as exc:
        print(f"forgetrace: pose-eval failed: {exc}", file=sys.stderr)
        return EXIT_FAILED
    if args.json:
        print(json.dumps(evaluation.to_json(), indent=2))
    else:
        print(evaluation.table())
    return EXIT_OK
