"""Issue 4's localization check on the twin, with near-perfect keypoints instead of the pose model.

The twin simulates the ``demo`` scenario; each step its cranes' 2-D ground truth (``sim.annotate``:
gripper box, gripper centre and arm tips) is projected through the scenario's true cameras, a
keypoint of a crane standing behind a nearer crane's box is hidden, keypoints get 1.5 px of
Gaussian noise, boxes 1 px, and 5 % of the detections are dropped (misses). The product side sees
only a site calibrated from a noisy (0.7 px) survey, never the true cameras. Per camera a SORT
tracker, then ``CraneLocalizer`` with each floor model (the paper's eq. 2-3, and triangulation
with P).

Measured against the true representative point (midpoint of the arm tips) at every frame where
a longitudinal and a transverse camera both see the crane (both arm tips visible), whatever
quality the estimate got: median and mean xy error, median height error. Identity errors are
counted on every step: an observation given to a crane whose track's detection came from the
other crane. Issue 4's targets: median xy < 150 mm, mean < 250 mm, median height < 300 mm, no
swaps; asserted for the better model, zero swaps for both. ``pytest -s`` prints the table.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import pytest

from backend.domain.calibration import calibrate_camera
from backend.domain.events import CranePosition
from backend.domain.site import Site
from sim.annotate import Annotation, Keypoint, annotate_targets, targets
from sim.camera import PinholeCamera
from sim.operations import simulate
from sim.scenario import load_scenario, site_for
from sim.survey import survey_site
from workers.detections import Detections
from workers.localization import CraneLocalizer, floor_model
from workers.tracking import SortTracker, Track

SCENARIO = "demo"
SEED = 7
DURATION_S = 1500.0
KEYPOINT_NOISE_PX = 1.5
BOX_NOISE_PX = 1.0
MISS_RATE = 0.05
SURVEY_NOISE_PX = 0.7
MODELS: tuple[Literal["homography", "projective"], ...] = ("homography", "projective")

TARGET_MEDIAN_XY_MM = 150.0
TARGET_MEAN_XY_MM = 250.0
TARGET_MEDIAN_Z_MM = 300.0


def calibrated_site(site: Site, cameras: Sequence[PinholeCamera], seed: int) -> Site:
    """``site`` with every camera calibrated from the twin's noisy survey (as a plant would)."""
    survey = survey_site(site, cameras, noise_px=SURVEY_NOISE_PX, seed=seed)
    calibrations = {cid: calibrate_camera(cid, s) for cid, s in survey.cameras.items()}
    data = site.model_dump(mode="python")
    for camera in data["cameras"]:
        calibration = calibrations[camera["id"]]
        assert calibration.projection is not None
        camera["homography"] = calibration.homography.tolist()
        camera["vertical_displacement"] = calibration.vertical_displacement.tolist()
        camera["projection"] = calibration.projection.tolist()
    return Site.model_validate(data)


def perceive(
    annotations: Sequence[Annotation],
    camera: PinholeCamera,
    truth: dict[str, tuple[float, float, float]],
    rng: np.random.Generator,
) -> tuple[list[Annotation], set[str]]:
    """Near-perfect detections of one frame, and the cranes whose arm tips are both visible."""
    depth = {
        a.object_id: float(camera.project(np.array([truth[a.object_id]]))[1][0])
        for a in annotations
    }
    detected: list[Annotation] = []
    visible: set[str] = set()
    for annotation in annotations:
        marks = []
        for mark in annotation.keypoints:
            visibility = mark.visibility
            for other in annotations:
                x0, y0, x1, y1 = other.box_px
                if (
                    other is not annotation
                    and depth[other.object_id] < depth[annotation.object_id]
                    and x0 <= mark.x_px <= x1
                    and y0 <= mark.y_px <= y1
                    and visibility == 2
                ):
                    visibility = 1  # behind the nearer crane's gripper
            u, v = rng.normal(0.0, KEYPOINT_NOISE_PX, 2)
            marks.append(Keypoint(mark.name, mark.x_px + u, mark.y_px + v, visibility))
        if marks[1].visibility == 2 and marks[2].visibility == 2:
            visible.add(annotation.object_id)
        if rng.random() < MISS_RATE:
            continue
        box = np.asarray(annotation.box_px) + rng.normal(0.0, BOX_NOISE_PX, 4)
        x0, x1 = sorted((float(box[0]), float(box[2])))
        y0, y1 = sorted((float(box[1]), float(box[3])))
        detected.append(
            Annotation(annotation.kind, annotation.object_id, (x0, y0, x1, y1), tuple(marks))
        )
    return detected, visible


@dataclass
class ModelResult:
    model: str
    xy_errors_mm: list[float] = field(default_factory=list)
    z_errors_mm: list[float] = field(default_factory=list)
    multi_view_xy_errors_mm: list[float] = field(default_factory=list)
    both_roles_frames: int = 0
    multi_view_frames: int = 0
    identity_errors: int = 0
    facts: list[CranePosition] = field(default_factory=list)

    @property
    def median_xy_mm(self) -> float:
        return float(np.median(self.xy_errors_mm))

    @property
    def mean_xy_mm(self) -> float:
        return float(np.mean(self.xy_errors_mm))

    @property
    def median_z_mm(self) -> float:
        return float(np.median(self.z_errors_mm))


@dataclass
class TwinRun:
    scenario: str
    seed: int
    results: dict[str, ModelResult]
    steps: int
    track_ids: dict[str, int]
    """How many tracks each camera's tracker started."""
    tracking_s: float
    """Wall time of the three trackers' updates."""
    localizing_s: dict[str, float]
    """Wall time of each model's localizer steps."""


def run_twin(scenario: str = SCENARIO, seed: int = SEED, duration_s: float = DURATION_S) -> TwinRun:
    """Simulate, perceive, track and localize; the errors of each floor model."""
    spec = load_scenario(scenario)
    site = site_for(spec)
    cameras = [c.pinhole() for c in spec.camera_layout.cameras]
    simulation = simulate(spec, site, seed, duration_s)
    product_site = calibrated_site(site, cameras, seed)
    # The twin knows the rails' order (cranes are parked by home x); a plant writes it down.
    homes = spec.cranes.home_x_mm
    x_order = {
        rail: tuple(
            sorted((c.id for c in site.cranes if c.rail == rail), key=lambda c: homes.get(c, 0.0))
        )
        for rail in {c.rail for c in site.cranes}
    }
    localizers = {
        name: CraneLocalizer(product_site, floor_model(product_site, name), x_order=x_order)
        for name in MODELS
    }
    trackers = {c.camera_id: SortTracker() for c in cameras}
    results: dict[str, ModelResult] = {name: ModelResult(name) for name in MODELS}
    rng = np.random.default_rng(seed)
    tracking_s = 0.0
    localizing_s: dict[str, float] = dict.fromkeys(MODELS, 0.0)
    for snapshot in simulation.snapshots:
        cranes = [t for t in targets(site, snapshot) if t.kind == "crane"]
        truth = {c.crane_id: c.representative_point for c in snapshot.cranes}
        roles_seeing: dict[str, set[str]] = {c: set() for c in truth}
        tracks: dict[str, list[Track]] = {}
        for camera in cameras:
            detected, visible = perceive(annotate_targets(cranes, camera, None), camera, truth, rng)
            for crane in visible:
                roles_seeing[crane].add(camera.role)
            frame = Detections.from_annotations(detected)
            began = time.perf_counter()
            tracks[camera.camera_id] = trackers[camera.camera_id].update(frame)
            tracking_s += time.perf_counter() - began
        truth_of = {(cid, t.track_id): t.truth_id for cid, ts in tracks.items() for t in ts}
        for name, localizer in localizers.items():
            result = results[name]
            began = time.perf_counter()
            facts = {f.crane: f for f in localizer.step(snapshot.time, tracks)}
            localizing_s[name] += time.perf_counter() - began
            result.facts.extend(facts.values())
            assert localizer.last_assignment is not None
            for crane, group in localizer.last_assignment.observations.items():
                if any(truth_of[(o.camera_id, o.track_id)] != crane for o in group):
                    result.identity_errors += 1
            for crane, (x, y, z) in truth.items():
                if len(roles_seeing[crane]) < 2:
                    continue
                result.both_roles_frames += 1
                fact = facts.get(crane)
                if fact is None:
                    continue
                error = float(np.hypot(fact.x - x, fact.y - y))
                result.xy_errors_mm.append(error)
                result.z_errors_mm.append(abs(fact.z - z))
                if fact.quality == "multi_view":
                    result.multi_view_frames += 1
                    result.multi_view_xy_errors_mm.append(error)
    return TwinRun(
        scenario,
        seed,
        results,
        len(simulation.snapshots),
        {c: t.started for c, t in trackers.items()},
        tracking_s,
        localizing_s,
    )


def format_table(run: TwinRun) -> str:
    lines = [
        f"twin {run.scenario!r}, seed {run.seed}, {run.steps} steps; keypoints "
        f"+-{KEYPOINT_NOISE_PX} px, {MISS_RATE:.0%} missed; survey {SURVEY_NOISE_PX} px; "
        f"tracks started {run.track_ids}",
        "model        frames  multi-view  median_xy  mean_xy  p95_xy  median_z  "
        "mv_median_xy  id_errors",
    ]
    for r in run.results.values():
        lines.append(
            f"{r.model:<12} {len(r.xy_errors_mm):>6} {r.multi_view_frames:>11} "
            f"{r.median_xy_mm:>10.0f} {r.mean_xy_mm:>8.0f} "
            f"{np.percentile(r.xy_errors_mm, 95):>7.0f} {r.median_z_mm:>9.0f} "
            f"{np.median(r.multi_view_xy_errors_mm):>13.0f} {r.identity_errors:>10}"
        )
    lines.append(
        f"speed: 3 trackers {3 * run.steps / run.tracking_s:.0f} updates/s; localizer "
        + ", ".join(f"{m} {run.steps / s:.0f} steps/s" for m, s in run.localizing_s.items())
    )
    return "\n".join(lines)


@pytest.fixture(scope="module")
def twin_run() -> TwinRun:
    return run_twin()


def test_the_comparison_table_covers_enough_frames(twin_run: TwinRun) -> None:
    print()
    print(format_table(twin_run))
    for result in twin_run.results.values():
        assert result.both_roles_frames >= 300
        # nearly every frame where both roles see a crane gets an estimate, mostly multi-view
        assert len(result.xy_errors_mm) >= 0.95 * result.both_roles_frames
        assert result.multi_view_frames >= 0.85 * result.both_roles_frames


def test_no_identity_swaps_with_either_model(twin_run: TwinRun) -> None:
    errors = {name: r.identity_errors for name, r in twin_run.results.items()}
    assert errors == dict.fromkeys(MODELS, 0)


def test_the_better_model_meets_issue_4s_targets(twin_run: TwinRun) -> None:
    best = min(twin_run.results.values(), key=lambda r: r.median_xy_mm)
    assert best.median_xy_mm < TARGET_MEDIAN_XY_MM
    assert best.mean_xy_mm < TARGET_MEAN_XY_MM
    assert best.median_z_mm < TARGET_MEDIAN_Z_MM


def test_the_projective_model_is_the_more_accurate(twin_run: TwinRun) -> None:
    projective = twin_run.results["projective"]
    paper = twin_run.results["homography"]
    assert projective.median_xy_mm < paper.median_xy_mm
    assert projective.mean_xy_mm < paper.mean_xy_mm
    assert projective.median_z_mm < paper.median_z_mm


def test_every_fact_is_valid_telemetry(twin_run: TwinRun) -> None:
    roles = {"c1": "longitudinal", "c2": "longitudinal", "c3": "transverse"}
    for result in twin_run.results.values():
        for fact in result.facts:
            seen_by = {roles[c] for c in fact.cameras or ()}
            if fact.quality == "multi_view":
                assert seen_by == {"longitudinal", "transverse"}
                assert fact.residual_mm is not None
            elif fact.quality == "single_view":
                assert len(seen_by) == 1
                assert (fact.residual_mm is None) == (len(fact.cameras or ()) == 1)
            else:
                assert fact.quality == "predicted"
                assert fact.cameras == ()
                assert fact.residual_mm is None
            assert 0.0 <= fact.z <= 18_600.0
