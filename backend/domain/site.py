"""The site: one validated description of a shop, read by workers, backend and the twin alike.

DESIGN.md principle 5. A site holds the floorplan extent, the regions a workpiece can rest in
(yard, furnaces, forging station, exit), the cameras with their calibration (the paper's
homography H_c and vertical displacement vector z_c of equation 2, and optionally a full 3x4
projection matrix), the cranes, the furnace doors and the thresholds theta (eq. 4) and delta
(Algorithm 1). Unknown keys are errors, so a typo in a site file never becomes a silent default.

``parse_site`` turns YAML text into a ``Site`` and raises ``SiteError`` whose message names the
source, the line, the field path and what is wrong.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import cached_property
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SecretStr,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_core import ErrorDetails

from backend.domain.periods import (
    DEFAULT_SHIFTS,
    PeriodError,
    ShiftPattern,
    parse_shifts,
    parse_zone,
)
from backend.domain.yaml_document import (
    DocumentError,
    Loc,
    format_path,
    load_mapping,
    validation_messages,
)

Point2 = tuple[float, float]
Identifier = Annotated[
    str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.:\-]*$")
]


class _SiteModel(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class FloorPlan(_SiteModel):
    """The shop's extent in the floorplan frame: origin at a yard corner, z up, millimetres."""

    width_mm: float = Field(gt=0, description="Extent along x, the long axis (the paper: 67 000).")
    depth_mm: float = Field(gt=0, description="Extent along y, across (the paper: 22 800).")
    height_mm: float = Field(gt=0, description="Clear height under the roof (the paper: 18 600).")


RegionKind = Literal["yard", "furnace", "forging", "exit"]
REACH_MM = 2000.0
"""How far before a furnace, the forging station or the exit a crane stands when it reaches into
it: it stops before the door and reaches in with its trolley (on the twin the bridge stops 1.2 m
before the door line)."""


class Region(_SiteModel):
    """A named area of the floor; a workpiece's region is the smallest one containing it."""

    name: Identifier = Field(description="Name shown to users, e.g. 'furnace-1'.")
    kind: RegionKind = Field(description="yard, furnace, forging or exit.")
    polygon: tuple[Point2, ...] = Field(
        min_length=3, description="Vertices (x, y) in mm, in order, not closed."
    )
    reach_depth_mm: float | None = Field(
        default=None,
        gt=0,
        description=(
            "How far past its edge on the cranes' side a crane reaching in sets a piece down "
            "(a furnace's hearth behind the door line). Unset: half the region's depth."
        ),
    )
    handling_point: Point2 | None = Field(
        default=None,
        description=(
            "The one spot (x, y) in mm where pieces are set down and picked up in the region, "
            "if there is one (a forging press's anvil): a handling by a crane reaching in is "
            "placed there, not where one far view puts the crane's bridge. Unset: at the "
            "bridge's x (reach_depth_mm)."
        ),
    )

    @field_validator("polygon")
    @classmethod
    def _has_area(cls, polygon: tuple[Point2, ...]) -> tuple[Point2, ...]:
        if abs(polygon_area(polygon)) < 1.0:
            raise ValueError("polygon has no area (vertices collinear or repeated)")
        return polygon

    @model_validator(mode="after")
    def _handling_point_inside(self) -> Region:
        point = self.handling_point
        if point is not None and not self.contains(*point):
            raise ValueError(
                f"handling_point ({point[0]:g}, {point[1]:g}) lies outside region {self.name!r}"
            )
        return self

    @property
    def area_mm2(self) -> float:
        return abs(polygon_area(self.polygon))

    def contains(self, x: float, y: float) -> bool:
        return point_in_polygon(x, y, self.polygon)

    def distance_mm(self, x: float, y: float) -> float:
        """How far (x, y) is from the region: 0 inside, else to its nearest edge."""
        if self.contains(x, y):
            return 0.0
        corners = self.polygon
        return min(
            _segment_distance(x, y, *a, *b)
            for a, b in zip(corners, [*corners[1:], *corners[:1]], strict=True)
        )

    def front_x(self, bridge_x: float) -> float:
        """The bridge's x nearest to ``bridge_x`` from which a crane reaches into the region
        (its span in x): a crane standing past a furnace's end handles at that end."""
        xs = [x for x, _ in self.polygon]
        return min(max(bridge_x, min(xs)), max(xs))

    def reach_point(self, bridge_x: float, stand_y: float) -> tuple[float, float]:
        """Where a crane standing at (``bridge_x``, ``stand_y``) handles inside the region when
        it reaches in with its trolley (along y, across the rails): at its bridge's x, kept
        within the region's width, ``reach_depth_mm`` past the region's edge on the crane's
        side (within the region), or half way through its depth when that is unset; at the
        region's ``handling_point`` when it has one. Cameras see only a furnace's door; this
        is the best guess at where inside the piece lies."""
        if self.handling_point is not None:
            return self.handling_point
        ys = [y for _, y in self.polygon]
        x = self.front_x(bridge_x)
        low, high = min(ys), max(ys)
        if self.reach_depth_mm is None:
            return x, (low + high) / 2
        depth = min(self.reach_depth_mm, high - low)
        return x, low + depth if stand_y <= (low + high) / 2 else high - depth


class Camera(_SiteModel):
    """A static camera and its calibration (equation 2: q(z) = H (p + z * z_c))."""

    id: Identifier = Field(description="Camera id, e.g. 'c1'.")
    role: Literal["longitudinal", "transverse"] = Field(
        description="Longitudinal views look along x, transverse across it (paper 3.1)."
    )
    source: SecretStr | None = Field(
        default=None,
        description="Stream URL (rtsp://, file path); may hold credentials, shown to admins only.",
    )
    frame_width_px: int = Field(gt=0, description="Frame width in pixels.")
    frame_height_px: int = Field(gt=0, description="Frame height in pixels.")
    fps: float = Field(gt=0, le=120, description="Frames per second the pipeline samples.")
    homography: tuple[tuple[float, float, float], ...] = Field(
        min_length=3,
        max_length=3,
        description="H_c, 3x3: image pixels (u, v, 1) to floor (x, y, 1) in mm at z = 0.",
    )
    vertical_displacement: tuple[float, float] = Field(
        description="z_c: image shift in pixels per mm of height that brings a point to the floor."
    )
    projection: tuple[tuple[float, float, float, float], ...] | None = Field(
        default=None,
        min_length=3,
        max_length=3,
        description="Optional full 3x4 projection matrix, floor (x, y, z, 1) mm to pixels.",
    )

    @field_validator("homography")
    @classmethod
    def _invertible(
        cls, rows: tuple[tuple[float, float, float], ...]
    ) -> tuple[tuple[float, float, float], ...]:
        matrix = np.asarray(rows, dtype=float)
        if np.linalg.cond(matrix) > 1e15:
            raise ValueError("homography is singular (it cannot map the image to the floor)")
        return rows

    @property
    def homography_matrix(self) -> np.ndarray:
        return np.asarray(self.homography, dtype=float)

    def frames(self, x: float, y: float, z: float, margin_px: float = 0.0) -> bool | None:
        """Whether the point (x, y, z) in mm lies in front of the camera and inside its frame,
        at least ``margin_px`` from every edge (``projection``). None without a projection:
        eq. 2 maps pixels to the floor, and says nothing of what a camera cannot see."""
        if self.projection is None:
            return None
        u, v, w = np.asarray(self.projection, dtype=float) @ np.array([x, y, z, 1.0])
        if w <= 0:
            return False
        u, v = u / w, v / w
        return bool(
            margin_px <= u <= self.frame_width_px - margin_px
            and margin_px <= v <= self.frame_height_px - margin_px
        )


class Crane(_SiteModel):
    """An overhead crane: a bridge along x, a trolley along y, a hoist in z, tongs."""

    id: Identifier = Field(description="Crane id used in every event, e.g. 'crane-1'.")
    name: str = Field(min_length=1, max_length=100, description="Name shown to users.")
    rail: Identifier = Field(description="Rail set; cranes on the same rails can never pass.")
    travel_height_mm: float | None = Field(
        default=None,
        ge=0,
        description=(
            "Height of the gripper when it travels and waits (the shop's practice): where a crane "
            "seen by one camera is assumed before any view pair has measured its height."
        ),
    )
    max_height_mm: float | None = Field(
        default=None,
        gt=0,
        description=(
            "The highest the gripper goes (the hoist's upper limit as the shop sets it): views "
            "that only agree above it are not this crane. Unset: the floorplan's height."
        ),
    )
    tong_length_mm: float | None = Field(
        default=None,
        gt=0,
        description=(
            "From the tongs' hinge (the pose model's gripper centre) down to the midpoint of the "
            "arm tips. Hanging tongs put the hinge straight above the representative point, so "
            "each view's hinge is a second sighting of the crane that multi-view fixes use too. "
            "Unset: fixes use the arm tips only."
        ),
    )


class FurnaceDoor(_SiteModel):
    """A furnace door, seen by the pose model as its left and right edge."""

    id: Identifier
    furnace: Identifier = Field(description="Name of the furnace region the door closes.")
    left: Point2 = Field(description="Floor position (x, y) of the left edge, mm.")
    right: Point2 = Field(description="Floor position (x, y) of the right edge, mm.")
    height_mm: float = Field(gt=0, description="Height of the door opening.")


class Thresholds(_SiteModel):
    theta_mm: float = Field(
        gt=0, description="Displacement per step below which a crane counts as stationary (eq. 4)."
    )
    delta_mm: float = Field(
        gt=0, description="Grasp proximity: the largest crane-workpiece distance (Algorithm 1)."
    )
    handling_height_mm: float | None = Field(
        default=None,
        gt=0,
        description=(
            "The highest the gripper is when it grasps or releases (the tallest workpiece plus "
            "a margin for the height's error). A stationary interval with fewer than three "
            "multi-view fixes at or below it (fewer than all, if it has under three) is not "
            "handling and is not classified; unset, every one is."
        ),
    )
    stillness_median_fixes: int = Field(
        default=5,
        ge=1,
        le=60,
        description=(
            "Eq. 4 is tested on the median of each crane's latest this many fixes, not on the "
            "raw fixes: one camera alone places a crane with metres of jitter "
            "(workers/proposal.py). 1: the raw fixes, as the paper."
        ),
    )
    min_handling_s: float = Field(
        default=8.0,
        ge=0,
        le=600,
        description=(
            "The shortest stationary interval that can hold a grasp or a release: the gripper "
            "comes down, closes or opens, and rises. A shorter one is not classified "
            "(workers/pipeline.py). 0: every one is."
        ),
    )
    reach_in_min_s: float | None = Field(
        default=None,
        gt=0,
        le=600,
        description=(
            "How long a crane must vanish at a stand before a furnace, the forging station or "
            "the exit (its trolley driving in, out of every camera's sight) for the stand to "
            "count as a handling there whatever its clips show: the clip's if it is sure of "
            "one, else a release if the crane's own latest primitive was a grasp, a grasp if "
            "not (workers/pipeline.py). Unset: the classifier alone decides."
        ),
    )
    reach_in_max_s: float | None = Field(
        default=None,
        gt=0,
        le=600,
        description=(
            "The longest such a stretch may last and still count: a crane hidden longer is "
            "parked out of sight rather than reaching in. Unset: no limit."
        ),
    )

    reach_in_slide_mm: float | None = Field(
        default=None,
        gt=0,
        le=20000,
        description=(
            "How far along the rails a reach-in's bridge may be moved from where its fixes put "
            "it, nearest place first, to where every camera that would frame the crane standing "
            "there saw it during the stand: one far camera alone places a bridge metres off, "
            "and a camera that frames a place and never saw the crane says it stood elsewhere "
            "(workers/pipeline.py). Needs every camera's projection. Unset: not moved."
        ),
    )

    grasp_at: float = Field(
        default=0.5,
        ge=0,
        le=1,
        description=(
            "Where a grasp's instant lies when no camera pair measured the gripper coming "
            "down: as a share of the stretch the crane was hidden at its stand (inside a "
            "furnace, at the press), from its last fix before (0) to its first after (1), or "
            "of the whole stand when it was in sight but seen along one line of sight only. "
            "The tongs line up, come down and close on the piece, and only the lift follows, "
            "so the instant lies past the middle (workers/pipeline.py). 0.5: the middle."
        ),
    )
    release_at: float = Field(
        default=0.5,
        ge=0,
        le=1,
        description="The same for a release: the tongs line up and come down before they open.",
    )

    @model_validator(mode="after")
    def _reach_in_window(self) -> Thresholds:
        low, high = self.reach_in_min_s, self.reach_in_max_s
        if high is not None and low is None:
            raise ValueError("thresholds.reach_in_max_s needs reach_in_min_s")
        if self.reach_in_slide_mm is not None and low is None:
            raise ValueError("thresholds.reach_in_slide_mm needs reach_in_min_s")
        if low is not None and high is not None and high < low:
            raise ValueError(
                f"thresholds.reach_in_max_s ({high:g} s) is shorter than reach_in_min_s ({low:g} s)"
            )
        return self


class Site(_SiteModel):
    name: str = Field(min_length=1, max_length=100, description="The shop's name.")
    floorplan: FloorPlan
    regions: tuple[Region, ...] = Field(min_length=1)
    cameras: tuple[Camera, ...] = Field(min_length=2)
    cranes: tuple[Crane, ...] = Field(min_length=1)
    furnace_doors: tuple[FurnaceDoor, ...] = ()
    thresholds: Thresholds
    localization: Literal["homography", "projective"] | None = Field(
        default=None,
        description=(
            "Floor localization model: 'projective' (triangulation with each camera's P; on the "
            "twin its median error is a third of the paper model's) or 'homography' (the "
            "paper's eq. 2-3). Unset: projective when every camera has P, else homography."
        ),
    )
    time_zone: str = Field(
        default="UTC",
        max_length=64,
        description=(
            "IANA time zone of the shop's wall clock (e.g. Asia/Seoul): reports cut days and "
            "shifts on it unless a request names another."
        ),
    )
    shifts: str = Field(
        default=DEFAULT_SHIFTS,
        max_length=400,
        description=(
            "Shift starts on the shop's clock, e.g. `06:00,14:00,22:00` or "
            "`early=06:00,late=14:00,night=22:00`: the shifts reports cut by default."
        ),
    )
    rail_order: dict[Identifier, tuple[Identifier, ...]] = Field(
        default_factory=dict,
        description=(
            "Per rail set, its cranes from low x to high x (they cannot pass each other, so "
            "this order is their identity); a rail not listed keeps the cranes' order above."
        ),
    )
    rail_separation_mm: float | None = Field(
        default=None,
        gt=0,
        description=(
            "The closest two neighbouring cranes of one rail set come along x (their bridges "
            "and bumpers); the localizer never places two neighbours much closer than this."
        ),
    )

    @field_validator("time_zone")
    @classmethod
    def _known_zone(cls, name: str) -> str:
        parse_zone(name)  # PeriodError is a ValueError: pydantic reports it at the field
        return name

    @model_validator(mode="after")
    def _consistent(self) -> Site:
        try:
            parse_shifts(self.shifts, parse_zone(self.time_zone))
        except PeriodError as exc:
            raise _InconsistencyError(("shifts",), str(exc)) from exc
        _unique("regions", "name", [r.name for r in self.regions])
        _unique("cameras", "id", [c.id for c in self.cameras])
        _unique("cranes", "id", [c.id for c in self.cranes])
        _unique("furnace_doors", "id", [d.id for d in self.furnace_doors])
        roles = {c.role for c in self.cameras}
        if roles != {"longitudinal", "transverse"}:
            raise _InconsistencyError(
                ("cameras",),
                "need at least one longitudinal and one transverse camera "
                f"(paper 3.1), found only {', '.join(sorted(roles))}",
            )
        width, depth = self.floorplan.width_mm, self.floorplan.depth_mm
        for index, region in enumerate(self.regions):
            for vertex, (x, y) in enumerate(region.polygon):
                if not (0 <= x <= width and 0 <= y <= depth):
                    raise _InconsistencyError(
                        ("regions", index, "polygon", vertex),
                        f"vertex ({x:g}, {y:g}) of region {region.name!r} lies outside "
                        f"the floorplan 0..{width:g} x 0..{depth:g} mm",
                    )
        if self.localization == "projective":
            for index, camera in enumerate(self.cameras):
                if camera.projection is None:
                    raise _InconsistencyError(
                        ("cameras", index, "projection"),
                        f"camera {camera.id!r} has no 3x4 projection, which localization "
                        "'projective' needs: calibrate it (forgetrace calibrate writes it) or "
                        "set localization: homography",
                    )
        on_rail: dict[str, list[str]] = {}
        for crane in self.cranes:
            on_rail.setdefault(crane.rail, []).append(crane.id)
        for rail, order in self.rail_order.items():
            if rail not in on_rail:
                raise _InconsistencyError(("rail_order", rail), f"no crane runs on rail {rail!r}")
            if sorted(order) != sorted(on_rail[rail]) or len(set(order)) != len(order):
                raise _InconsistencyError(
                    ("rail_order", rail),
                    f"must list each crane of rail {rail!r} once, {sorted(on_rail[rail])}, "
                    f"got {list(order)}",
                )
        furnaces = {r.name for r in self.regions if r.kind == "furnace"}
        for index, door in enumerate(self.furnace_doors):
            if door.furnace not in furnaces:
                raise _InconsistencyError(
                    ("furnace_doors", index, "furnace"),
                    f"door {door.id!r} names no furnace region: {door.furnace!r}",
                )
        return self

    def reached_into(self, x: float, y: float) -> Region | None:
        """The furnace, forging station or exit a crane standing at (x, y) can reach into: the
        nearest within ``REACH_MM`` (the one containing it first), if any."""
        near = [
            (region.distance_mm(x, y), region.name, region)
            for region in self.regions
            if region.kind != "yard"
        ]
        within = [entry for entry in near if entry[0] <= REACH_MM]
        return min(within, key=lambda entry: entry[:2])[2] if within else None

    def cameras_framing(
        self, x: float, y: float, z: float, margin_px: float = 0.0
    ) -> frozenset[str] | None:
        """The ids of the cameras whose frame holds (x, y, z) (``Camera.frames``); None unless
        every camera has a projection."""
        framing = {camera.id: camera.frames(x, y, z, margin_px) for camera in self.cameras}
        if any(frames is None for frames in framing.values()):
            return None
        return frozenset(camera for camera, frames in framing.items() if frames)

    def region_at(self, x: float, y: float) -> Region | None:
        """The smallest region containing (x, y), so a furnace inside the yard wins over it."""
        for (x0, y0, x1, y1), region in self._regions_smallest_first:
            if x0 <= x <= x1 and y0 <= y <= y1 and region.contains(x, y):
                return region
        return None

    @cached_property
    def _regions_smallest_first(
        self,
    ) -> tuple[tuple[tuple[float, float, float, float], Region], ...]:
        # The fold asks for a region at every release: test bounding boxes first, and stop at
        # the first (smallest) polygon that contains the point.
        ordered = sorted(enumerate(self.regions), key=lambda item: (item[1].area_mm2, item[0]))
        return tuple((_bounds(region.polygon), region) for _, region in ordered)

    def camera(self, camera_id: str) -> Camera:
        for camera in self.cameras:
            if camera.id == camera_id:
                return camera
        raise KeyError(camera_id)

    @property
    def crane_ids(self) -> tuple[str, ...]:
        return tuple(c.id for c in self.cranes)

    @property
    def floor_model_name(self) -> Literal["homography", "projective"]:
        """The localization model in force (``localization``, or the best the cameras allow)."""
        if self.localization is not None:
            return self.localization
        if all(camera.projection is not None for camera in self.cameras):
            return "projective"
        return "homography"

    def cranes_along_x(self) -> dict[str, tuple[str, ...]]:
        """Per rail set, its crane ids from low x to high x (``rail_order``, else file order)."""
        rails: dict[str, tuple[str, ...]] = {}
        for crane in self.cranes:
            rails[crane.rail] = (*rails.get(crane.rail, ()), crane.id)
        return {rail: tuple(self.rail_order.get(rail, members)) for rail, members in rails.items()}

    @property
    def shift_pattern(self) -> ShiftPattern:
        """``shifts`` on ``time_zone``'s clock (both checked when the site was loaded)."""
        return parse_shifts(self.shifts, parse_zone(self.time_zone))

    def public_view(self) -> dict[str, Any]:
        """The site as JSON with camera sources redacted (for everyone but admins)."""
        data = self.model_dump(mode="json")
        for camera in data["cameras"]:
            camera["source"] = None if camera["source"] is None else "redacted"
        return data


class _InconsistencyError(ValueError):
    """A cross-field problem, located at a field path so ``parse_site`` can name its line."""

    def __init__(self, loc: tuple[int | str, ...], problem: str) -> None:
        super().__init__(f"{format_path(loc)}: {problem}")
        self.loc = loc
        self.problem = problem


def _unique(field: str, key: str, ids: Sequence[str]) -> None:
    seen: dict[str, int] = {}
    for index, value in enumerate(ids):
        if value in seen:
            raise _InconsistencyError(
                (field, index, key), f"duplicate {key} {value!r} (also {field}[{seen[value]}])"
            )
        seen[value] = index


def polygon_area(polygon: Sequence[Point2]) -> float:
    """Signed area by the shoelace formula (positive counter-clockwise), mm^2."""
    total = 0.0
    for (x0, y0), (x1, y1) in zip(polygon, [*polygon[1:], *polygon[:1]], strict=True):
        total += x0 * y1 - x1 * y0
    return total / 2.0


def _bounds(polygon: Sequence[Point2]) -> tuple[float, float, float, float]:
    xs = [x for x, _ in polygon]
    ys = [y for _, y in polygon]
    return (min(xs), min(ys), max(xs), max(ys))


def point_in_polygon(x: float, y: float, polygon: Sequence[Point2]) -> bool:
    """Even-odd ray casting; points on an edge count as inside."""
    inside = False
    count = len(polygon)
    for i in range(count):
        x0, y0 = polygon[i]
        x1, y1 = polygon[(i + 1) % count]
        if _on_segment(x, y, x0, y0, x1, y1):
            return True
        if (y0 > y) != (y1 > y):
            crossing = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
            if x < crossing:
                inside = not inside
    return inside


def _segment_distance(x: float, y: float, x0: float, y0: float, x1: float, y1: float) -> float:
    dx, dy = x1 - x0, y1 - y0
    length2 = dx * dx + dy * dy
    t = 0.0 if length2 == 0 else max(0.0, min(1.0, ((x - x0) * dx + (y - y0) * dy) / length2))
    return math.hypot(x - (x0 + t * dx), y - (y0 + t * dy))


def _on_segment(x: float, y: float, x0: float, y0: float, x1: float, y1: float) -> bool:
    if not (min(x0, x1) <= x <= max(x0, x1) and min(y0, y1) <= y <= max(y0, y1)):
        return False
    cross = (x1 - x0) * (y - y0) - (y1 - y0) * (x - x0)
    return abs(cross) <= 1e-9 * max(1.0, abs(x1 - x0) + abs(y1 - y0)) ** 2


class SiteError(ValueError):
    """A site file that cannot be used; the message names source, line, field and problem."""


def parse_site(text: str, source: str = "<site>") -> Site:
    """Parse and validate a site from YAML text. ``source`` names it in error messages."""
    try:
        root, data = load_mapping(text, source, "a site file")
    except DocumentError as exc:
        raise SiteError(str(exc)) from exc
    try:
        return Site.model_validate(data)
    except ValidationError as exc:
        raise SiteError(validation_messages(exc, root, source, _to_inconsistent_field)) from exc


def _to_inconsistent_field(error: ErrorDetails, loc: Loc, message: str) -> tuple[Loc, str]:
    # Cross-field checks run on the whole site; their error says which field they are about.
    cause = error.get("ctx", {}).get("error")
    if isinstance(cause, _InconsistencyError):
        return loc + cause.loc, cause.problem
    return loc, message
