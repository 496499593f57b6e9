"""``forgetrace sim generate``: one seeded day of the twin, written as a plant's run folder.

The orchestration of issue 3 (items 3, 4, 7) and DESIGN.md's command line contract. From a
scenario, a seed and a duration, ``generate`` writes::

    DIR/site.yaml                    the scenario's site, calibrated the way a plant would do it
    DIR/cameras/<cam>.mp4            one H.264 video per camera (sim.video)
    DIR/cameras/<cam>.frames.jsonl   each frame's time and status (ok, dropped, frozen)
    DIR/truth/events.jsonl ...       sim.truth's files: events, facts, cranes, workpieces, intervals
    DIR/truth/annotations/<cam>.jsonl  per frame, the 2-D boxes (projected and visible) and
                                       keypoints (sim.annotate)
    DIR/truth/cameras.json           the TRUE camera matrices (K, R, t, distortion, P)
    DIR/truth/survey.yaml            the measured landmarks the calibration used (sim.survey)
    DIR/truth/calibration_report.json  how well each calibration fits, and how far from the truth
    DIR/run.json                     what was generated, with which versions, and how long it took

Stages: **simulate** (``sim.operations``: snapshots and ground truth), **render** (every
snapshot through every camera with that camera's realism and faults, ``sim.render``, streamed
into ffmpeg; frames are never all held), **assemble** (joining the video segments), **truth**
(``sim.truth.write_truth`` plus the true cameras) and **calibrate** (``sim.survey`` measures
floor points and points of known height with pixel noise; the product's own
``backend.domain.calibration.calibrate_camera`` turns them into the homography, vertical
displacement vector of equation 2 and projection matrix; ``backend.sites.rewrite`` writes them
into the site text, comments kept). The product never sees the true matrices.

Speed: with the paper's realism a 640x480 frame costs about 14 ms of one core to render and
annotate and x264 about 4 ms to encode, so a 2-hour, 3-camera run (21,600 frames, ~400 CPU
seconds) is CPU-bound. Each camera's frames are cut into segments of
``SEGMENT_FRAMES`` frames (a whole number of keyframe intervals); a process pool renders and
encodes segments in parallel (each worker owns its camera's caches and an ffmpeg of its own), and
the segments are joined without re-encoding (ffmpeg's concat demuxer, ``-c copy``). Segments are
fixed by the frame count alone, never by the number of workers, so the files are the same
whatever the pool size. Every frame's randomness is a pure function of (seed, camera, instant)
(``sim.effects``), so a segment renders exactly what an uninterrupted camera would; a segment
that starts inside a freeze is primed with the last frame the camera really rendered before it.
The pool starts its workers with ``spawn`` (no inherited threads or locks), so a script that
calls ``generate`` with more than one worker needs the usual ``if __name__ == "__main__":``.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import platform
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field, replace
from datetime import datetime, timedelta
from importlib import metadata, resources
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from backend.domain.calibration import (
    CalibrationError,
    CameraCalibration,
    apply_homography,
    calibrate_camera,
)
from backend.domain.site import Site, SiteError
from backend.domain.survey import Survey, survey_to_yaml
from backend.domain.timestamps import format_time
from backend.sites import DEFAULT_SITE_NAME
from backend.sites.rewrite import CameraCalibrationValues, SiteRewriteError, rewrite_calibration
from sim.annotate import frame_record, targets
from sim.camera import PinholeCamera
from sim.effects import FrameStatus, Realism
from sim.operations import simulate
from sim.render import CameraView, Frame
from sim.scenario import Scenario, ScenarioError, site_for
from sim.scene import dynamic_scene, static_scene
from sim.state import ShopSnapshot
from sim.survey import DEFAULT_NOISE_PX, survey_site
from sim.truth import write_truth
from sim.video import FFMPEG, VideoError, VideoWriter, timestamps_path

SEGMENT_FRAMES = 900
"""Frames per render job: 15 minutes at 1 FPS (a multiple of the keyframe interval)."""
KEYFRAME_INTERVAL = 10
TRUE_PIXEL_TOLERANCE_PX = 2.0
"""A calibration further than this from the true camera at a surveyed floor point is flagged."""
OUTPUTS = ("site.yaml", "run.json", "cameras", "truth", "preview")
"""What a run folder holds (``clear_run`` removes exactly these)."""
_PARTS = ".parts"

Progress = Callable[[str, int, int], None]
"""``progress(stage, done, total)``: called as a stage advances (render: frames done)."""


class GenerateError(RuntimeError):
    """The run cannot be generated (a scenario that does not fit its site, a failed encoder)."""


@dataclass(frozen=True)
class CameraOutput:
    camera_id: str
    video: Path
    frames: int
    dropped: int
    frozen: int


@dataclass(frozen=True)
class CameraFit:
    """One camera's calibration: its fit to the survey and its distance from the true camera."""

    camera_id: str
    floor_points: int
    height_points: int
    reprojection_rms_px: float
    reprojection_max_px: float
    true_pixel_rms_px: float
    """Surveyed floor points through the calibrated floor-to-image map versus the true camera."""
    true_pixel_max_px: float

    def to_json(self) -> dict[str, Any]:
        return {
            "floor_points": self.floor_points,
            "height_points": self.height_points,
            "reprojection_rms_px": round(self.reprojection_rms_px, 4),
            "reprojection_max_px": round(self.reprojection_max_px, 4),
            "true_pixel_rms_px": round(self.true_pixel_rms_px, 4),
            "true_pixel_max_px": round(self.true_pixel_max_px, 4),
        }


@dataclass(frozen=True)
class GenerateReport:
    run_dir: Path
    scenario: str
    seed: int
    duration_s: float
    start: datetime
    cameras: tuple[CameraOutput, ...]
    calibration: tuple[CameraFit, ...]
    truth_digest: str
    workers: int
    stages_s: dict[str, float] = field(default_factory=dict)
    """Wall seconds of each stage (simulate, render, assemble, truth, calibrate)."""
    wall_s: float = 0.0
    warnings: tuple[str, ...] = ()
    """What a user of the run should know (a calibration far from the true camera)."""

    @property
    def frames(self) -> int:
        """Frames written over all cameras."""
        return sum(c.frames for c in self.cameras)

    @property
    def realtime_factor(self) -> float:
        """Shop seconds generated per wall-clock second."""
        return self.duration_s / self.wall_s if self.wall_s > 0 else float("inf")


@dataclass(frozen=True)
class SegmentJob:
    """One camera's frames ``first_frame`` .. ``first_frame + len(snapshots) - 1``."""

    site: Site
    camera: PinholeCamera
    camera_index: int
    realism: Realism
    seed: int
    start: datetime
    fps: float
    first_frame: int
    snapshots: tuple[ShopSnapshot, ...]
    prime: ShopSnapshot | None
    """The frame whose image a freeze at the start of the segment repeats (rendered, not kept)."""
    video: Path
    annotations: Path


@dataclass(frozen=True)
class SegmentResult:
    camera_id: str
    first_frame: int
    frames: int
    video: Path
    annotations: Path
    wall_s: float


# --- scenario to renderer ---------------------------------------------------------------------


def camera_realism(scenario: Scenario) -> dict[str, Realism]:
    """Each camera's ``sim.effects.Realism`` from the scenario's realism and fault levels.

    The scenario's names map onto the renderer's knobs (flicker_amplitude -> flicker,
    lighting_drift_* -> drift, glare_strength -> glare; no plumes, no smoke); fault windows
    (start_s, duration_s) of a camera become its (start_s, end_s) windows. Knobs the scenario
    does not have (shot noise, hanging chains) keep the renderer's defaults.
    """
    spec = scenario.realism
    ids = [c.id for c in scenario.camera_layout.cameras]
    for window in (*scenario.faults.dropouts, *scenario.faults.frozen):
        if window.camera not in ids:
            raise ScenarioError(
                f"faults: camera {window.camera!r} is not in the camera layout "
                f"(it has {', '.join(ids)})"
            )
    base = replace(
        Realism(),
        sensor_noise_sigma=spec.sensor_noise_sigma,
        jpeg_quality=spec.jpeg_quality,
        flicker=spec.flicker_amplitude,
        drift=spec.lighting_drift_amplitude,
        drift_period_s=spec.lighting_drift_period_s,
        glare=spec.glare_strength,
        smoke_density=spec.smoke_density if spec.smoke_plumes > 0 else 0.0,
        vibration_px=spec.vibration_px,
        occluders=tuple((o.min_mm, o.max_mm) for o in spec.occluders),
    )
    return {
        camera_id: replace(
            base,
            dropouts=tuple(
                (w.start_s, w.start_s + w.duration_s)
                for w in scenario.faults.dropouts
                if w.camera == camera_id
            ),
            frozen=tuple(
                (w.start_s, w.start_s + w.duration_s)
                for w in scenario.faults.frozen
                if w.camera == camera_id
            ),
        )
        for camera_id in ids
    }


def site_text(scenario: Scenario) -> tuple[str, str]:
    """(text, source) of the scenario's site file, to be rewritten with the calibration."""
    if scenario.site is None:
        package = resources.files("backend.sites")
        return package.joinpath(DEFAULT_SITE_NAME).read_text(encoding="utf-8"), DEFAULT_SITE_NAME
    path = Path(scenario.site)
    try:
        return path.read_text(encoding="utf-8"), str(path)
    except OSError as exc:
        raise ScenarioError(f"site {path}: cannot read: {exc.strerror or exc}") from exc


def _check_cameras(scenario: Scenario, site: Site) -> None:
    """Every scenario camera is a site camera of the same frame size and rate."""
    problems = []
    site_ids = [c.id for c in site.cameras]
    for spec in scenario.camera_layout.cameras:
        if spec.id not in site_ids:
            problems.append(
                f"camera {spec.id} of scenario {scenario.name!r} is not in the site "
                f"{site.name!r} (it has {', '.join(site_ids)})"
            )
            continue
        camera = site.camera(spec.id)
        if (camera.frame_width_px, camera.frame_height_px) != (spec.width, spec.height):
            problems.append(
                f"camera {spec.id}: the scenario renders {spec.width}x{spec.height}, the site "
                f"says {camera.frame_width_px}x{camera.frame_height_px}"
            )
        if abs(camera.fps - spec.fps) > 1e-9:
            problems.append(
                f"camera {spec.id}: the scenario runs it at {spec.fps:g} FPS, the site at "
                f"{camera.fps:g} FPS"
            )
        if spec.width % 2 or spec.height % 2:
            problems.append(f"camera {spec.id}: H.264 needs an even frame size")
    if problems:
        raise ScenarioError("\n".join(problems))


# --- the run ----------------------------------------------------------------------------------


def generate(
    scenario: Scenario,
    seed: int,
    duration_s: float | None,
    out_dir: Path,
    progress: Progress | None = None,
    *,
    workers: int | None = None,
    segment_frames: int = SEGMENT_FRAMES,
    survey_noise_px: float = DEFAULT_NOISE_PX,
) -> GenerateReport:
    """Generate a run of ``scenario`` from ``seed`` into ``out_dir`` (see the module docstring).

    ``duration_s`` None is the scenario's own. ``workers``: render processes (None: one per
    core, at most one per segment; 1 renders in this process). The folder is created; files of
    an earlier run in it are overwritten (``clear_run`` removes them first).
    """
    started = time.perf_counter()
    out_dir = Path(out_dir)
    report = progress or (lambda stage, done, total: None)
    if segment_frames <= 0 or segment_frames % KEYFRAME_INTERVAL:
        raise ValueError(f"segment_frames must be a positive multiple of {KEYFRAME_INTERVAL}")
    site = site_for(scenario)
    text, source = site_text(scenario)
    _check_cameras(scenario, site)
    realism = camera_realism(scenario)
    cameras = [spec.pinhole() for spec in scenario.camera_layout.cameras]
    stages: dict[str, float] = {}

    mark = time.perf_counter()
    simulation = simulate(scenario, site, seed, duration_s)
    duration = len(simulation.snapshots) * simulation.step_s
    stages["simulate"] = time.perf_counter() - mark
    report("simulate", 1, 1)

    out_dir.mkdir(parents=True, exist_ok=True)
    parts = out_dir / _PARTS
    shutil.rmtree(parts, ignore_errors=True)
    jobs = segment_jobs(
        scenario, site, cameras, realism, seed, simulation.snapshots, parts, segment_frames
    )
    total_frames = sum(len(job.snapshots) for job in jobs)
    pool_size = _pool_size(workers, len(jobs))

    mark = time.perf_counter()
    results = _render_all(jobs, pool_size, lambda done: report("render", done, total_frames))
    stages["render"] = time.perf_counter() - mark

    mark = time.perf_counter()
    outputs = _assemble(out_dir, cameras, results)
    shutil.rmtree(parts, ignore_errors=True)
    stages["assemble"] = time.perf_counter() - mark
    report("assemble", 1, 1)

    mark = time.perf_counter()
    truth_dir = write_truth(simulation.truth, out_dir)
    _write_json(truth_dir / "cameras.json", true_cameras_json(cameras, scenario))
    stages["truth"] = time.perf_counter() - mark
    report("truth", 1, 1)

    mark = time.perf_counter()
    survey = survey_site(site, cameras, noise_px=survey_noise_px, seed=seed)
    fits = calibrate_run(out_dir, site, text, source, survey, cameras)
    stages["calibrate"] = time.perf_counter() - mark
    report("calibrate", 1, 1)

    result = GenerateReport(
        run_dir=out_dir,
        scenario=scenario.name,
        seed=seed,
        duration_s=duration,
        start=scenario.start_time,
        cameras=tuple(outputs),
        calibration=tuple(fits),
        truth_digest=simulation.truth.digest(),
        workers=pool_size,
        stages_s=stages,
        wall_s=time.perf_counter() - started,
        warnings=tuple(_calibration_warnings(fits)),
    )
    _write_json(out_dir / "run.json", run_manifest(result, scenario, survey_noise_px))
    return result


def clear_run(out_dir: Path) -> None:
    """Remove what a run writes (``OUTPUTS``) from ``out_dir``; anything else stays."""
    for name in (*OUTPUTS, _PARTS):
        path = Path(out_dir) / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        elif path.exists() or path.is_symlink():
            path.unlink()


def _pool_size(workers: int | None, jobs: int) -> int:
    if workers is not None and workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    wanted = workers if workers is not None else (os.cpu_count() or 1)
    return max(1, min(wanted, jobs))


def segment_jobs(
    scenario: Scenario,
    site: Site,
    cameras: Sequence[PinholeCamera],
    realism: dict[str, Realism],
    seed: int,
    snapshots: Sequence[ShopSnapshot],
    parts: Path,
    segment_frames: int,
) -> list[SegmentJob]:
    """The render jobs, segment-major so that every camera advances together."""
    start = scenario.start_time
    per_camera: list[list[SegmentJob]] = []
    specs = scenario.camera_layout.cameras
    for index, (spec, camera) in enumerate(zip(specs, cameras, strict=True)):
        every = round(scenario.fps / spec.fps)
        shots = tuple(snapshots[::every])
        effects = realism[camera.camera_id]
        statuses = [effects.status((s.time - start).total_seconds()) for s in shots]
        jobs = []
        for first in range(0, len(shots), segment_frames):
            segment = shots[first : first + segment_frames]
            prime = _prime_index(statuses, first, len(segment))
            stem = f"{camera.camera_id}.{first // segment_frames:05d}"
            jobs.append(
                SegmentJob(
                    site=site,
                    camera=camera,
                    camera_index=index,
                    realism=effects,
                    seed=seed,
                    start=start,
                    fps=spec.fps,
                    first_frame=first,
                    snapshots=segment,
                    prime=None if prime is None else shots[prime],
                    video=parts / f"{stem}.mp4",
                    annotations=parts / f"{stem}.annotations.jsonl",
                )
            )
        per_camera.append(jobs)
    ordered: list[SegmentJob] = []
    for k in range(max(len(jobs) for jobs in per_camera)):
        ordered.extend(jobs[k] for jobs in per_camera if k < len(jobs))
    return ordered


def _prime_index(statuses: Sequence[FrameStatus], first: int, count: int) -> int | None:
    """The frame before ``first`` whose image a freeze early in the segment would repeat.

    ``sim.render.CameraView`` keeps the last frame it rendered: an ``ok`` one, or a frozen one
    with nothing earlier to repeat. None when the segment needs no such frame.
    """
    needed = False
    for status in statuses[first : first + count]:
        if status == "ok":
            break
        if status == "frozen":
            needed = True
            break
    if not needed:
        return None
    last: int | None = None
    for k in range(first):
        if statuses[k] == "ok" or (statuses[k] == "frozen" and last is None):
            last = k
    return last


def _render_all(
    jobs: Sequence[SegmentJob], pool_size: int, done: Callable[[int], None]
) -> list[SegmentResult]:
    frames = 0
    results: list[SegmentResult] = []
    if pool_size == 1:
        for job in jobs:
            results.append(render_segment(job))
            frames += len(job.snapshots)
            done(frames)
        return results
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(pool_size, mp_context=context, initializer=_init_worker) as pool:
        futures: dict[Future[SegmentResult], SegmentJob] = {
            pool.submit(render_segment, job): job for job in jobs
        }
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                error = future.exception()
                if error is not None:
                    pool.shutdown(wait=True, cancel_futures=True)
                    raise error
                results.append(future.result())
                frames += len(futures[future].snapshots)
                done(frames)
    return results


def _init_worker() -> None:
    """A render process: one core of its own, so OpenCV must not spread over the others."""
    cv2.setNumThreads(1)


def segment_frames(job: SegmentJob) -> Iterator[Frame]:
    """The frames of one segment, exactly as an uninterrupted ``sim.render.CameraView``."""
    view = CameraView(
        job.site, job.camera, job.camera_index, job.realism, job.seed, static_scene(job.site)
    )

    def frame(snapshot: ShopSnapshot) -> Frame:
        elapsed = (snapshot.time - job.start).total_seconds()
        dynamic = dynamic_scene(job.site, snapshot)
        return view.frame(snapshot, dynamic, targets(job.site, snapshot), elapsed)

    if job.prime is not None:
        frame(job.prime)
    for snapshot in job.snapshots:
        yield frame(snapshot)


def render_segment(job: SegmentJob) -> SegmentResult:
    """Render and encode one segment into its part files (runs in a worker process)."""
    started = time.perf_counter()
    job.video.parent.mkdir(parents=True, exist_ok=True)
    cam = job.camera
    with (
        VideoWriter(
            job.video, cam.width_px, cam.height_px, job.fps, keyframe_interval=KEYFRAME_INTERVAL
        ) as writer,
        job.annotations.open("w", encoding="utf-8") as log,
    ):
        for offset, frame in enumerate(segment_frames(job)):
            writer.write(frame.image, frame.time, frame.status)
            record = frame_record(
                job.first_frame + offset,
                frame.time,
                frame.status,
                frame.offset_px,
                frame.annotations,
            )
            log.write(json.dumps(record) + "\n")
    return SegmentResult(
        cam.camera_id,
        job.first_frame,
        len(job.snapshots),
        job.video,
        job.annotations,
        time.perf_counter() - started,
    )


def _assemble(
    out_dir: Path, cameras: Sequence[PinholeCamera], results: Sequence[SegmentResult]
) -> list[CameraOutput]:
    """Join each camera's segments into ``cameras/<id>.mp4`` and its frame and annotation logs."""
    videos = out_dir / "cameras"
    annotations = out_dir / "truth" / "annotations"
    videos.mkdir(parents=True, exist_ok=True)
    annotations.mkdir(parents=True, exist_ok=True)
    outputs = []
    for camera in cameras:
        parts = sorted(
            (r for r in results if r.camera_id == camera.camera_id), key=lambda r: r.first_frame
        )
        video = videos / f"{camera.camera_id}.mp4"
        _join_videos([p.video for p in parts], video)
        counts = {"dropped": 0, "frozen": 0}
        index = 0
        with timestamps_path(video).open("w", encoding="utf-8") as log:
            for part in parts:
                for line in timestamps_path(part.video).read_text(encoding="utf-8").splitlines():
                    record = json.loads(line)
                    record["frame"] = index
                    log.write(json.dumps(record) + "\n")
                    counts[record["status"]] = counts.get(record["status"], 0) + 1
                    index += 1
        with (annotations / f"{camera.camera_id}.jsonl").open("wb") as out:
            for part in parts:
                with part.annotations.open("rb") as segment:
                    shutil.copyfileobj(segment, out)
        outputs.append(
            CameraOutput(camera.camera_id, video, index, counts["dropped"], counts["frozen"])
        )
    return outputs


def _join_videos(parts: Sequence[Path], out: Path) -> None:
    """Concatenate H.264 MP4 segments without re-encoding (each starts with a keyframe)."""
    if len(parts) == 1:
        os.replace(parts[0], out)
        return
    listing = out.with_name(f".{out.stem}.concat.txt")
    listing.write_text("".join(f"file '{p.resolve()}'\n" for p in parts), encoding="utf-8")
    command = [
        FFMPEG, "-hide_banner", "-loglevel", "error", "-y", "-f", "concat", "-safe", "0",
        "-i", str(listing), "-c", "copy", "-movflags", "+faststart", str(out),
    ]  # fmt: skip
    try:
        done = subprocess.run(command, capture_output=True, text=True, check=False)
    except OSError as exc:
        raise VideoError(f"cannot start ffmpeg ({FFMPEG}): {exc}") from exc
    finally:
        listing.unlink(missing_ok=True)
    if done.returncode != 0:
        raise VideoError(f"ffmpeg could not join the segments of {out}: {done.stderr.strip()}")


# --- truth and calibration --------------------------------------------------------------------


def true_cameras_json(cameras: Sequence[PinholeCamera], scenario: Scenario) -> dict[str, Any]:
    """The twin's secret: each true camera's K, R, t, distortion and P (ground truth only)."""
    fps = {spec.id: spec.fps for spec in scenario.camera_layout.cameras}
    return {
        "note": (
            "The true cameras of the twin: ground truth only; the product is calibrated from "
            "survey.yaml. Camera frame = R @ floorplan + t (mm); pixel = K (distorted normalised "
            "point), distortion in OpenCV order (k1, k2, p1, p2, k3); P = K [R | t] ignores it."
        ),
        "cameras": {
            c.camera_id: {
                "role": c.role,
                "width_px": c.width_px,
                "height_px": c.height_px,
                "fps": fps[c.camera_id],
                "centre_mm": c.centre_mm.tolist(),
                "K": c.intrinsics.tolist(),
                "R": c.rotation.tolist(),
                "t": c.translation.tolist(),
                "distortion": list(c.distortion),
                "P": c.projection_matrix.tolist(),
            }
            for c in cameras
        },
    }


def calibrate_run(
    out_dir: Path,
    site: Site,
    text: str,
    source: str,
    survey: Survey,
    cameras: Sequence[PinholeCamera],
) -> list[CameraFit]:
    """Write ``truth/survey.yaml``, the calibrated ``site.yaml`` and the calibration report."""
    truth = out_dir / "truth"
    truth.mkdir(parents=True, exist_ok=True)
    (truth / "survey.yaml").write_text(
        survey_to_yaml(survey, header="What the twin's surveyor measured (sim.survey)."),
        encoding="utf-8",
    )
    calibrations: list[CameraCalibration] = []
    for camera in cameras:
        try:
            calibrations.append(
                calibrate_camera(camera.camera_id, survey.cameras[camera.camera_id])
            )
        except CalibrationError as exc:
            raise GenerateError(
                f"camera {camera.camera_id} cannot be calibrated from its survey "
                f"({exc}): it sees too little of the shop's landmarks"
            ) from exc
    values = {
        c.camera_id: CameraCalibrationValues(c.homography, c.vertical_displacement, c.projection)
        for c in calibrations
    }
    try:
        calibrated = rewrite_calibration(text, values, source=source)
    except (SiteRewriteError, SiteError) as exc:
        raise GenerateError(f"cannot write the calibration into {source}: {exc}") from exc
    header = (
        f"# Generated by forgetrace sim generate: {source} with the cameras calibrated from\n"
        "# truth/survey.yaml by the product's own routine (forgetrace calibrate).\n"
    )
    (out_dir / "site.yaml").write_text(header + calibrated, encoding="utf-8")
    fits = [_fit(c, survey, camera) for c, camera in zip(calibrations, cameras, strict=True)]
    report = {
        "note": (
            "reprojection_*: the fit to the survey's own clicks (floor_mm through the calibrated "
            "floor-to-image map versus the clicked pixel); true_pixel_*: the same floor points "
            "versus where the true camera sees them."
        ),
        "survey": survey.note,
        "cameras": {
            c.camera_id: {
                **fit.to_json(),
                "floor_rms_mm": round(c.report.floor_rms_mm, 2),
                "floor_max_mm": round(c.report.floor_max_mm, 2),
                "displacement_rms_px": round(c.report.displacement_rms_px, 4),
                "equation2_rms_mm": round(c.report.equation2_rms_mm, 2),
                "equation2_max_mm": round(c.report.equation2_max_mm, 2),
                "projection_rms_px": _rounded(c.report.projection_rms_px, 4),
                "projection_max_px": _rounded(c.report.projection_max_px, 4),
                "projection_note": c.report.projection_note,
            }
            for c, fit in zip(calibrations, fits, strict=True)
        },
    }
    _write_json(truth / "calibration_report.json", report)
    return fits


def _fit(calibration: CameraCalibration, survey: Survey, camera: PinholeCamera) -> CameraFit:
    points = survey.cameras[camera.camera_id].floor_points
    floor_mm = np.array([p.floor_mm for p in points], dtype=float)
    seen = apply_homography(np.linalg.inv(calibration.homography), floor_mm)
    true_px, _ = camera.project(np.column_stack([floor_mm, np.zeros(len(floor_mm))]))
    errors = np.linalg.norm(seen - true_px, axis=1)
    report = calibration.report
    return CameraFit(
        camera.camera_id,
        report.floor_point_count,
        report.height_point_count,
        report.reprojection_rms_px,
        report.reprojection_max_px,
        float(np.sqrt(np.mean(errors**2))),
        float(errors.max()),
    )


def _calibration_warnings(fits: Sequence[CameraFit]) -> list[str]:
    return [
        f"camera {fit.camera_id}: the calibrated homography puts surveyed floor points up to "
        f"{fit.true_pixel_max_px:.1f} px (RMS {fit.true_pixel_rms_px:.1f} px) from where the true "
        f"camera sees them (tolerance {TRUE_PIXEL_TOLERANCE_PX:g} px): lens distortion the "
        "pinhole calibration cannot model, or landmarks outside its view; see "
        "truth/calibration_report.json"
        for fit in fits
        if fit.true_pixel_max_px > TRUE_PIXEL_TOLERANCE_PX
    ]


def _rounded(value: float | None, digits: int) -> float | None:
    return None if value is None else round(value, digits)


def run_manifest(report: GenerateReport, scenario: Scenario, noise_px: float) -> dict[str, Any]:
    """``run.json``: what was generated, from what, with which software, how fast."""
    return {
        "scenario": report.scenario,
        "description": scenario.description,
        "seed": report.seed,
        "duration_s": report.duration_s,
        "start": format_time(report.start),
        "end": format_time(report.start + timedelta(seconds=report.duration_s)),
        "fps": scenario.fps,
        "frames": report.frames,
        "cameras": [
            {
                "id": c.camera_id,
                "video": str(c.video.relative_to(report.run_dir)),
                "fps": spec.fps,
                "width_px": spec.width,
                "height_px": spec.height,
                "role": spec.role,
                "frames": c.frames,
                "dropped": c.dropped,
                "frozen": c.frozen,
            }
            for c, spec in zip(report.cameras, scenario.camera_layout.cameras, strict=True)
        ],
        "survey_noise_px": noise_px,
        "truth_digest": report.truth_digest,
        "versions": versions(),
        "workers": report.workers,
        "stages_s": {name: round(seconds, 3) for name, seconds in report.stages_s.items()},
        "wall_s": round(report.wall_s, 3),
        "realtime_factor": round(report.realtime_factor, 2),
        "warnings": list(report.warnings),
    }


def versions() -> dict[str, str]:
    """The software that made the run (forgetrace, Python, NumPy, OpenCV, ffmpeg)."""
    try:
        forgetrace = metadata.version("forgetrace")
    except metadata.PackageNotFoundError:
        forgetrace = "unknown"
    try:
        banner = subprocess.run(
            [FFMPEG, "-version"], capture_output=True, text=True, check=False
        ).stdout.splitlines()
        ffmpeg = banner[0].removeprefix("ffmpeg version ").split(" ")[0] if banner else "unknown"
    except OSError:
        ffmpeg = "unknown"
    return {
        "forgetrace": forgetrace,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "opencv": cv2.__version__,
        "ffmpeg": ffmpeg,
        "platform": sys.platform,
    }


def _write_json(path: Path, data: dict[str, Any]) -> None:
    path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
