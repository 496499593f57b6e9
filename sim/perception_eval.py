"""Scoring the perception front end on a generated run: crane 3-D positions against the truth.

``evaluate_perception(run_dir, estimator)`` decodes the run's camera videos in lockstep (one
frame per camera per instant; a ``dropped`` frame is absent, as it would be live), runs
``workers.perception.FrontEnd`` on the run's own calibrated ``site.yaml`` and compares each
``CranePosition`` with the true representative point of ``truth/cranes.jsonl`` (the midpoint
of the arm tips). It reports what issue 4 asks, per floor model in the site:

- the frames where both a longitudinal and a transverse camera see the crane (per the 2-D
  ground truth: the crane is annotated in an ``ok`` frame with both arm tips visible), and over
  those the xy error (median, mean, 95th percentile) and the height error (median), and the
  share of them the localizer reported as a multi-view fix;
- every position reported ``single_view`` (one role's views; its height held, not measured), and
  its xy error: what the proposals and the facts placed from one far view stand on;
- identity errors: observations the localizer assigned to one crane whose detection is, by the
  ground truth (box IoU of at least ``IDENTITY_IOU``), the other crane;
- throughput: wall seconds of decoding, pose, tracking and localization, and the real-time
  factor (shop time over the sum of those).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from backend.domain.site import Site, SiteError
from backend.domain.timestamps import parse_time
from backend.sites import load_site
from sim.annotate import Annotation
from sim.recording import CameraRecording, RecordingError, read_run
from workers.detections import CRANE
from workers.localization import StepAssignment
from workers.perception import FrontEnd, PerceptionStep
from workers.pose import PoseEstimator
from workers.tracking import Track, iou_matrix

IDENTITY_IOU = 0.3


class PerceptionEvalError(RuntimeError):
    """A run that cannot be scored (missing or malformed files); names the file."""


@dataclass
class PerceptionEvaluation:
    run: str
    model: str
    floor_model: str
    steps: int = 0
    shop_seconds: float = 0.0
    both_roles_frames: int = 0
    reported_frames: int = 0
    multi_view_frames: int = 0
    xy_errors_mm: list[float] = field(default_factory=list)
    z_errors_mm: list[float] = field(default_factory=list)
    single_view_xy_errors_mm: list[float] = field(default_factory=list)
    """Every position reported ``single_view``: one role's views, the height held, not measured."""
    identity_errors: int = 0
    observations: int = 0
    decode_seconds: float = 0.0
    pose_seconds: float = 0.0
    tracking_seconds: float = 0.0
    localization_seconds: float = 0.0

    @property
    def pipeline_seconds(self) -> float:
        return (
            self.decode_seconds + self.pose_seconds + self.tracking_seconds
        ) + self.localization_seconds

    @property
    def realtime_factor(self) -> float:
        return self.shop_seconds / self.pipeline_seconds if self.pipeline_seconds else math.inf

    def to_json(self) -> dict[str, Any]:
        xy = np.asarray(self.xy_errors_mm)
        z = np.asarray(self.z_errors_mm)
        single = np.asarray(self.single_view_xy_errors_mm)

        def stat(values: np.ndarray, fn: Callable[[np.ndarray], float]) -> float | None:
            return round(float(fn(values)), 1) if len(values) else None

        def spread(values: np.ndarray) -> dict[str, float | None]:
            return {
                "median": stat(values, np.median),
                "mean": stat(values, np.mean),
                "p95": stat(values, lambda v: np.percentile(v, 95)),
            }

        return {
            "run": self.run,
            "model": self.model,
            "floor_model": self.floor_model,
            "steps": self.steps,
            "both_roles_frames": self.both_roles_frames,
            "reported_frames": self.reported_frames,
            "multi_view_share": (
                round(self.multi_view_frames / self.both_roles_frames, 4)
                if self.both_roles_frames
                else None
            ),
            "xy_error_mm": spread(xy),
            "z_error_mm": {"median": stat(z, np.median), "mean": stat(z, np.mean)},
            "single_view": {"positions": len(single), "xy_error_mm": spread(single)},
            "identity_errors": self.identity_errors,
            "observations": self.observations,
            "throughput": {
                "decode_s": round(self.decode_seconds, 2),
                "pose_s": round(self.pose_seconds, 2),
                "tracking_s": round(self.tracking_seconds, 2),
                "localization_s": round(self.localization_seconds, 2),
                "realtime_factor": round(self.realtime_factor, 2),
            },
        }

    def table(self) -> str:
        j = self.to_json()
        xy, z = j["xy_error_mm"], j["z_error_mm"]
        single = j["single_view"]["xy_error_mm"]
        t = j["throughput"]
        return "\n".join(
            [
                f"run {self.run}: {self.steps} steps, model {self.model}, floor model "
                f"{self.floor_model}",
                f"  frames with a longitudinal and a transverse view: {self.both_roles_frames} "
                f"(reported {self.reported_frames}, multi-view share {j['multi_view_share']})",
                f"  xy error mm: median {xy['median']} (target < 150), mean {xy['mean']} "
                f"(target < 250), p95 {xy['p95']}",
                f"  height error mm: median {z['median']} (target < 300)",
                f"  single-view positions: {j['single_view']['positions']}, xy error mm: median "
                f"{single['median']}, mean {single['mean']}, p95 {single['p95']}",
                f"  identity errors: {self.identity_errors} of {self.observations} "
                "observations (target: none)",
                f"  seconds: decode {t['decode_s']}, pose {t['pose_s']}, tracking "
                f"{t['tracking_s']}, localization {t['localization_s']}; real-time factor "
                f"{t['realtime_factor']}x",
            ]
        )


def _truth_points(path: Path) -> dict[tuple[datetime, str], tuple[float, float, float]]:
    points: dict[tuple[datetime, str], tuple[float, float, float]] = {}
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise PerceptionEvalError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
            key = (parse_time(record["time"]), str(record["crane"]))
            points[key] = (float(record["x"]), float(record["y"]), float(record["z"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise PerceptionEvalError(f"{path}:{number}: malformed crane record ({exc})") from exc
    return points


def _sees(annotation: Annotation) -> bool:
    tips = [k for k in annotation.keypoints if k.name != "gripper_centre"]
    return annotation.kind == "crane" and len(tips) == 2 and all(k.visibility == 2 for k in tips)


def _truth_of_tracks(tracks: Sequence[Track], annotations: Sequence[Annotation]) -> dict[int, str]:
    """Track id -> the crane its box covers best (IoU at least ``IDENTITY_IOU``)."""
    cranes = [a for a in annotations if a.kind == "crane"]
    live = [t for t in tracks if t.class_id == CRANE and t.matched]
    if not cranes or not live:
        return {}
    iou = iou_matrix(
        np.array([t.box_xyxy for t in live]), np.array([a.box_px for a in cranes], dtype=float)
    )
    found = {}
    for i, track in enumerate(live):
        j = int(np.argmax(iou[i]))
        if iou[i, j] >= IDENTITY_IOU:
            found[track.track_id] = cranes[j].object_id
    return found


def evaluate_perception(
    run_dir: Path,
    estimator: PoseEstimator,
    *,
    model_name: str = "model",
    site: Site | None = None,
    max_steps: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> PerceptionEvaluation:
    """Run the front end over ``run_dir`` and score it (module docstring)."""
    run_dir = Path(run_dir)
    try:
        recording = read_run(run_dir)
        site = site or load_site(run_dir / "site.yaml")
    except (RecordingError, SiteError) as exc:
        raise PerceptionEvalError(str(exc)) from exc
    truth = _truth_points(run_dir / "truth" / "cranes.jsonl")
    roles = {c.id: c.role for c in site.cameras}
    missing = sorted({c.camera_id for c in recording.cameras} - set(roles))
    if missing:
        raise PerceptionEvalError(f"{run_dir}: camera(s) {missing} are not in its site.yaml")
    front = FrontEnd(site, estimator)
    result = PerceptionEvaluation(recording.name, model_name, site.floor_model_name)
    counts = {len(c.frames) for c in recording.cameras}
    steps = min(counts)
    if max_steps is not None:
        steps = min(steps, max_steps)
    # One decoding pass per camera, the cameras in step: frame k of each, then k + 1.
    videos = [camera.images(range(steps)) for camera in recording.cameras]
    first: datetime | None = None
    try:
        for k in range(steps):
            began = time.perf_counter()
            frames = {}
            for camera, video in zip(recording.cameras, videos, strict=True):
                _, image = next(video)
                if camera.frames[k].status != "dropped":
                    rgb = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
                    frames[camera.camera_id] = np.asarray(rgb, dtype=np.uint8)
            result.decode_seconds += time.perf_counter() - began
            now = recording.cameras[0].frames[k].time
            first = first or now
            step = front.step(now, frames)
            assignment = front.localizer.last_assignment
            _score(result, step, assignment, recording.cameras, k, roles, truth)
            result.steps += 1
            result.shop_seconds = (now - first).total_seconds() + 1.0 / site.cameras[0].fps
            if progress is not None:
                progress(k + 1, steps)
    except RecordingError as exc:
        raise PerceptionEvalError(str(exc)) from exc
    finally:
        for video in videos:
            video.close()
    result.pose_seconds = front.seconds.pose
    result.tracking_seconds = front.seconds.tracking
    result.localization_seconds = front.seconds.localization
    return result


def _score(
    result: PerceptionEvaluation,
    step: PerceptionStep,
    assignment: StepAssignment | None,
    cameras: Sequence[CameraRecording],
    k: int,
    roles: Mapping[str, str],
    truth: dict[tuple[datetime, str], tuple[float, float, float]],
) -> None:
    now = cameras[0].frames[k].time
    seeing: dict[str, set[str]] = {}
    owners: dict[tuple[str, int], str] = {}
    for camera in cameras:
        frame = camera.frames[k]
        if frame.status != "ok":
            continue
        for annotation in frame.annotations:
            if _sees(annotation):
                seeing.setdefault(annotation.object_id, set()).add(roles[camera.camera_id])
        for track_id, crane in _truth_of_tracks(
            step.tracks.get(camera.camera_id, []), frame.annotations
        ).items():
            owners[(camera.camera_id, track_id)] = crane
    if assignment is not None:
        for crane, group in assignment.observations.items():
            for observation in group:
                result.observations += 1
                owner = owners.get((observation.camera_id, observation.track_id))
                if owner is not None and owner != crane:
                    result.identity_errors += 1
    reported = {p.crane: p for p in step.positions}
    for crane, position in reported.items():
        point = truth.get((now, crane))
        if position.quality == "single_view" and point is not None:
            error = math.hypot(position.x - point[0], position.y - point[1])
            result.single_view_xy_errors_mm.append(float(error))
    for crane, views in seeing.items():
        if len(views) < 2:
            continue
        result.both_roles_frames += 1
        fact = reported.get(crane)
        point = truth.get((now, crane))
        if fact is None or point is None:
            continue
        result.reported_frames += 1
        result.multi_view_frames += fact.quality == "multi_view"
        result.xy_errors_mm.append(float(math.hypot(fact.x - point[0], fact.y - point[1])))
        result.z_errors_mm.append(abs(fact.z - point[2]))
