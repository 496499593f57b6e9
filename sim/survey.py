"""The twin's calibration survey: measuring the shop the way a plant does (issue 3, item 4).

A plant calibrates a camera by picking, in one frame, points whose floorplan positions it knows
from the drawings: rail ends, furnace door corners, region corners, painted floor marks, and
points of known height above known floor points (door tops, column tops at rail height). The
twin does the same with its true cameras (``sim.camera.PinholeCamera``): it projects each
landmark, adds Gaussian pixel noise (a person clicking), keeps what the camera sees (in front
of it, inside the frame), and returns a ``backend.domain.survey.Survey`` for the product's
``forgetrace calibrate``. The true matrices never leave the twin.

What a surveyor cannot see is not measured: floor marks inside a furnace (behind its door) are
left out as floor points; a column top above one is still measured, with its floor position
taken from the drawing (``floor_mm`` without ``floor_image_px``).

``equation2_error_table`` measures what the paper's constant vertical displacement costs: for
a calibrated camera it compares eq. 2 at the true height with the true floor position.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from backend.domain.calibration import (
    CameraCalibration,
    floor_at_height,
    floor_from_projection,
)
from backend.domain.site import Site
from backend.domain.survey import CameraSurvey, FloorPoint, HeightPoint, Survey
from sim.camera import Array, PinholeCamera

RAIL_HEIGHT_MM = 14_000.0
"""Top of the crane rails above the floor (the twin's shop; the yard is 18.6 m high)."""
COLUMN_SPACING_MM = 6_000.0
"""Building columns carry the rails along both long walls at this spacing."""
MARK_SPACING_MM = (5_000.0, 4_000.0)
"""Painted floor marks on a grid over the yard, (along x, along y)."""
DEFAULT_NOISE_PX = 0.7


@dataclass(frozen=True)
class Landmark:
    """A point whose floorplan position is known from the drawings."""

    name: str
    floor_mm: tuple[float, float]
    height_mm: float = 0.0
    """0 for a floor point; otherwise a point this high above ``floor_mm``."""


def shop_landmarks(
    site: Site,
    *,
    rail_height_mm: float = RAIL_HEIGHT_MM,
    column_spacing_mm: float = COLUMN_SPACING_MM,
    mark_spacing_mm: tuple[float, float] = MARK_SPACING_MM,
) -> list[Landmark]:
    """The points a plant's surveyor would use, in a fixed order (names are unique)."""
    width, depth = site.floorplan.width_mm, site.floorplan.depth_mm
    floor: dict[tuple[float, float], str] = {}

    def add_floor(name: str, xy: tuple[float, float]) -> None:
        key = (round(xy[0], 1), round(xy[1], 1))
        floor.setdefault(key, name)

    for x in (0.0, width):
        for y in (0.0, depth):
            add_floor(f"rail-end-x{x:.0f}-y{y:.0f}", (x, y))
    for door in site.furnace_doors:
        add_floor(f"{door.id}-left", door.left)
        add_floor(f"{door.id}-right", door.right)
    for region in site.regions:
        if region.kind == "furnace":
            continue  # its corners are behind the door face; the door corners stand in
        for index, vertex in enumerate(region.polygon):
            add_floor(f"{region.name}-corner-{index}", vertex)
    step_x, step_y = mark_spacing_mm
    for x in np.arange(step_x / 2, width, step_x):
        for y in np.arange(step_y / 2, depth, step_y):
            add_floor(f"mark-x{x:.0f}-y{y:.0f}", (float(x), float(y)))

    landmarks = [
        Landmark(name, xy)
        for xy, name in floor.items()
        if not _behind_furnace_door(site, xy[0], xy[1])
    ]
    elevated: list[Landmark] = []
    for door in site.furnace_doors:
        elevated.append(Landmark(f"{door.id}-left-top", door.left, door.height_mm))
        elevated.append(Landmark(f"{door.id}-right-top", door.right, door.height_mm))
    for x in np.arange(0.0, width + 1.0, column_spacing_mm):
        for y in (0.0, depth):
            elevated.append(
                Landmark(f"column-x{x:.0f}-y{y:.0f}-top", (float(x), y), rail_height_mm)
            )
    for x in (0.0, width):
        for y in (0.0, depth):
            name = f"rail-end-x{x:.0f}-y{y:.0f}-top"
            if all(e.floor_mm != (x, y) for e in elevated):
                elevated.append(Landmark(name, (x, y), rail_height_mm))
    return landmarks + elevated


def survey_camera(
    camera: PinholeCamera,
    landmarks: Sequence[Landmark],
    rng: np.random.Generator,
    *,
    noise_px: float = DEFAULT_NOISE_PX,
    site: Site | None = None,
) -> CameraSurvey:
    """What a surveyor measures in ``camera``'s image: visible landmarks, clicked with noise.

    A height point's floor mark is measured in the image where the camera sees it (and it is not
    inside a furnace of ``site``), with the same click as the floor point at that position.
    """
    floor_marks = [lm for lm in landmarks if lm.height_mm == 0]
    elevated = [lm for lm in landmarks if lm.height_mm != 0]
    floor_points: list[FloorPoint] = []
    seen_floor: dict[tuple[float, float], tuple[float, float]] = {}
    for landmark, pixel in zip(
        floor_marks, _measure(camera, floor_marks, rng, noise_px), strict=True
    ):
        if pixel is None:
            continue
        floor_points.append(
            FloorPoint(name=landmark.name, image_px=pixel, floor_mm=landmark.floor_mm)
        )
        seen_floor[landmark.floor_mm] = pixel
    below = [Landmark(lm.name, lm.floor_mm) for lm in elevated]
    height_points: list[HeightPoint] = []
    for landmark, top, bottom in zip(
        elevated,
        _measure(camera, elevated, rng, noise_px),
        _measure(camera, below, rng, noise_px),
        strict=True,
    ):
        if top is None:
            continue
        if landmark.floor_mm in seen_floor:
            bottom = seen_floor[landmark.floor_mm]
        if site is not None and _behind_furnace_door(site, *landmark.floor_mm):
            bottom = None
        height_points.append(
            HeightPoint(
                name=landmark.name,
                image_px=top,
                floor_image_px=bottom,
                floor_mm=landmark.floor_mm,
                height_mm=landmark.height_mm,
            )
        )
    return CameraSurvey(floor_points=tuple(floor_points), height_points=tuple(height_points))


def survey_site(
    site: Site,
    cameras: Sequence[PinholeCamera],
    *,
    noise_px: float = DEFAULT_NOISE_PX,
    seed: int = 0,
    landmarks: Sequence[Landmark] | None = None,
) -> Survey:
    """The survey of every camera; the same seed gives the same clicks."""
    points = shop_landmarks(site) if landmarks is None else list(landmarks)
    streams = np.random.SeedSequence(seed).spawn(len(cameras))
    return Survey(
        note=(
            f"Twin survey of {site.name}: {len(points)} landmarks, "
            f"pixel noise sigma {noise_px:g} px, seed {seed}."
        ),
        cameras={
            camera.camera_id: survey_camera(
                camera, points, np.random.default_rng(stream), noise_px=noise_px, site=site
            )
            for camera, stream in zip(cameras, streams, strict=True)
        },
    )


@dataclass(frozen=True)
class Equation2Error:
    """Floor error (mm) of a point at known height localized through one calibrated camera."""

    camera_id: str
    height_mm: float
    count: int
    mean_mm: float
    max_mm: float
    projective_mean_mm: float | None
    """The same points through the estimated P (issue 4's projective model), if any."""
    projective_max_mm: float | None


def equation2_error_table(
    camera: PinholeCamera,
    calibration: CameraCalibration,
    site: Site,
    heights_mm: Sequence[float] = (1000.0, 3000.0, 5000.0),
    grid_step_mm: float = 1000.0,
) -> list[Equation2Error]:
    """How far eq. 2 at the true height lands from the true (x, y), over the visible floor.

    Points on a grid over the cranes' work area (the floorplan outside the furnaces), at each
    height, projected through the true camera; kept where both the point and the floor point
    below it are in the frame.
    """
    width, depth = site.floorplan.width_mm, site.floorplan.depth_mm
    xs, ys = np.meshgrid(
        np.arange(grid_step_mm / 2, width, grid_step_mm),
        np.arange(grid_step_mm / 2, depth, grid_step_mm),
    )
    floor_xy = np.array(
        [
            (x, y)
            for x, y in zip(xs.ravel(), ys.ravel(), strict=True)
            if (region := site.region_at(float(x), float(y))) is None or region.kind != "furnace"
        ]
    )
    rows: list[Equation2Error] = []
    for height in heights_mm:
        points = np.column_stack([floor_xy, np.full(len(floor_xy), height)])
        pixels, depth_mm = camera.project(points)
        below, below_depth = camera.project(np.column_stack([floor_xy, np.zeros(len(floor_xy))]))
        seen = (depth_mm > 0) & camera.in_frame(pixels) & (below_depth > 0) & camera.in_frame(below)
        if not seen.any():
            continue
        q = floor_at_height(
            calibration.homography, calibration.vertical_displacement, pixels[seen], height
        )
        errors = np.linalg.norm(q - floor_xy[seen], axis=1)
        projective: Array | None = None
        if calibration.projection is not None:
            xy = floor_from_projection(calibration.projection, pixels[seen], height)
            projective = np.linalg.norm(xy - floor_xy[seen], axis=1)
        rows.append(
            Equation2Error(
                camera_id=camera.camera_id,
                height_mm=float(height),
                count=int(seen.sum()),
                mean_mm=float(errors.mean()),
                max_mm=float(errors.max()),
                projective_mean_mm=None if projective is None else float(projective.mean()),
                projective_max_mm=None if projective is None else float(projective.max()),
            )
        )
    return rows


def format_equation2_table(rows: Sequence[Equation2Error]) -> str:
    """The rows as a small text table (mean / max mm per camera and height)."""
    lines = ["camera  z_mm  points  eq2_mean_mm  eq2_max_mm  P_mean_mm  P_max_mm"]
    for row in rows:
        p_mean = "-" if row.projective_mean_mm is None else f"{row.projective_mean_mm:.1f}"
        p_max = "-" if row.projective_max_mm is None else f"{row.projective_max_mm:.1f}"
        lines.append(
            f"{row.camera_id:<7} {row.height_mm:>5.0f} {row.count:>7d} {row.mean_mm:>12.1f} "
            f"{row.max_mm:>11.1f} {p_mean:>10} {p_max:>9}"
        )
    return "\n".join(lines)


def _measure(
    camera: PinholeCamera,
    landmarks: Sequence[Landmark],
    rng: np.random.Generator,
    noise_px: float,
) -> list[tuple[float, float] | None]:
    """Each landmark's clicked pixel (rounded to 0.001 px), or None where the camera misses it."""
    if not landmarks:
        return []
    world = np.array([(*lm.floor_mm, lm.height_mm) for lm in landmarks], dtype=float)
    pixels, depth = camera.project(world)
    clicked = pixels + rng.normal(0.0, noise_px, size=pixels.shape)
    visible = (depth > 0) & camera.in_frame(clicked)
    return [
        (round(float(u), 3), round(float(v), 3)) if keep else None
        for (u, v), keep in zip(clicked, visible, strict=True)
    ]


def _behind_furnace_door(site: Site, x: float, y: float) -> bool:
    """In a furnace region but not on its door face: hidden from every camera by the furnace."""
    for region in site.regions:
        if region.kind != "furnace" or not region.contains(x, y):
            continue
        doors = [d for d in site.furnace_doors if d.furnace == region.name]
        corners = region.polygon
        on_door_face = any(
            _on_line(door.left, a, b) and _on_line(door.right, a, b) and _on_line((x, y), a, b)
            for door in doors
            for a, b in zip(corners, [*corners[1:], corners[0]], strict=True)
        )
        if not on_door_face:
            return True
    return False


def _on_line(point: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> bool:
    """``point`` on the segment a-b (within 1 mm)."""
    (px, py), (ax, ay), (bx, by) = point, a, b
    length = float(np.hypot(bx - ax, by - ay))
    if length == 0:
        return False
    if abs((bx - ax) * (py - ay) - (by - ay) * (px - ax)) / length > 1.0:
        return False
    along = ((px - ax) * (bx - ax) + (py - ay) * (by - ay)) / length
    return -1.0 <= along <= length + 1.0
