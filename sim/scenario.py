"""Scenario files: what the twin's shop does in a day, and how its cameras see it.

A scenario is one YAML file (``sim/scenarios/NAME.yaml`` or any path) validated by ``Scenario``:
the cranes' drives (paper section 4.1: two overhead cranes on one rail set), how they handle a
workpiece (Table 4: grasp about 59 s, release 42 s, none 38 s from stop to start), pauses with no
handling (about a third of stationary intervals are "none", Table 8), the workpieces' arrivals,
sizes (the shortest 800 mm, section 4.1) and routes (yard, furnace, forging, back, dispatch through
the exit; 7-9 grasps a workpiece, Table 9), the work split between the cranes (Table 8: one crane
did about nine times the other's work), the camera layout (Fig. 5: c1, c2 longitudinal, c3
transverse, 1 FPS) and the realism and fault levels the renderer applies.

Unknown keys are errors and every field says what it means. ``load_scenario(name_or_path)``
reads a built-in by name or a file by path; ``ScenarioError`` names the source and the field;
``site_for(scenario)`` is the site it runs on (its ``site`` file, or the paper's shop).
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from backend.domain.site import Site, SiteError, parse_site
from backend.domain.timestamps import UtcTime
from backend.domain.yaml_document import DocumentError, load_mapping, validation_messages
from backend.sites import default_site
from sim.camera import PinholeCamera
from sim.kinematics import AxisLimits, CraneLimits

SCENARIO_DIR = Path(__file__).with_name("scenarios")
Point3 = tuple[float, float, float]
NonNegative = Annotated[float, Field(ge=0)]


class ScenarioError(ValueError):
    """A scenario that cannot be used; the message names the source and the field."""


class _Model(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class Range(_Model):
    """A closed interval [min, max] a value is drawn from uniformly."""

    min: float = Field(description="Smallest value.")
    max: float = Field(description="Largest value (equal to min for a constant).")

    @model_validator(mode="after")
    def _ordered(self) -> Range:
        if self.max < self.min:
            raise ValueError(f"max ({self.max:g}) is below min ({self.min:g})")
        return self


class Drive(_Model):
    """One crane drive's limits."""

    max_speed_mm_s: float = Field(gt=0, description="Top speed, mm/s.")
    max_accel_mm_s2: float = Field(gt=0, description="Acceleration and deceleration, mm/s^2.")

    def limits(self) -> AxisLimits:
        return AxisLimits(self.max_speed_mm_s, self.max_accel_mm_s2)


class CraneKinematics(_Model):
    """Drive limits of every crane (a forging-shop crane: bridge ~1.2 m/s, hoist ~0.15 m/s)."""

    bridge: Drive = Field(
        default=Drive(max_speed_mm_s=1200, max_accel_mm_s2=300),
        description="The bridge, moving along x on the rails.",
    )
    trolley: Drive = Field(
        default=Drive(max_speed_mm_s=500, max_accel_mm_s2=250),
        description="The trolley, moving along y on the bridge.",
    )
    hoist: Drive = Field(
        default=Drive(max_speed_mm_s=150, max_accel_mm_s2=200),
        description="The hoist, moving the tongs in z.",
    )

    def limits(self) -> CraneLimits:
        return CraneLimits(self.bridge.limits(), self.trolley.limits(), self.hoist.limits())


class Cranes(_Model):
    """How the site's cranes move and share the work."""

    kinematics: CraneKinematics = Field(default=CraneKinematics(), description="Drive limits.")
    rail_x_mm: Range = Field(
        default=Range(min=1000, max=66000),
        description="Reach of the representative point along x on the rails.",
    )
    min_separation_mm: float = Field(
        default=6000, gt=0, description="Least bridge distance between cranes on one rail set."
    )
    travel_height_mm: float = Field(
        default=1800, gt=0, description="Height of the tong tips while travelling."
    )
    work_split: dict[str, float] = Field(
        default_factory=dict,
        description="Relative share of jobs each crane id is assigned (missing ids: 0).",
    )
    home_x_mm: dict[str, float] = Field(
        default_factory=dict,
        description="Where each crane (by id) starts and parks along x when it has no job.",
    )
    reassign_after_s: float = Field(
        default=900,
        gt=0,
        description="A job waiting this long for its crane goes to an idle crane that can reach.",
    )


class Handling(_Model):
    """Grasp (lower with tongs open, close, lift) and release (lower, open, lift) timings."""

    tong_open_s: Range = Field(default=Range(min=4, max=7), description="Opening the tongs.")
    tong_close_s: Range = Field(default=Range(min=6, max=10), description="Closing the tongs.")
    grasp_align_s: Range = Field(
        default=Range(min=1, max=9),
        description="Fine positioning over the workpiece before lowering to grasp.",
    )
    release_align_s: Range = Field(
        default=Range(min=0, max=2), description="Fine positioning before lowering to release."
    )
    tong_clearance_mm: float = Field(
        default=500, ge=0, description="How much wider than the workpiece the tongs open."
    )
    empty_tong_opening_mm: float = Field(
        default=600, gt=0, description="Tong opening while travelling without a workpiece."
    )


class Pauses(_Model):
    """Stationary pauses with no handling: the paper's "none" intervals (Table 4: ~38 s)."""

    loaded_stop_probability: float = Field(
        default=0.45, ge=0, le=1, description="Chance a loaded travel stops once on the way."
    )
    loaded_stop_s: Range = Field(
        default=Range(min=20, max=60), description="Length of a loaded stop."
    )
    idle_wait_probability: float = Field(
        default=0.45, ge=0, le=1, description="Chance an empty travel stops once on the way."
    )
    idle_wait_s: Range = Field(default=Range(min=15, max=55), description="Length of an idle wait.")


class Doors(_Model):
    """Furnace doors slide up before a crane reaches in and close after it leaves."""

    travel_s: float = Field(default=15, gt=0, description="Closed to fully open (and back), s.")
    approach_mm: float = Field(
        default=1200, gt=0, description="Where the crane waits for the door: this far before it."
    )


class Arrivals(_Model):
    """When raw workpieces arrive in the yard: a count per period, or an interarrival time."""

    per_period: int | None = Field(
        default=None, ge=1, description="Workpieces arriving in each period (paper: 8)."
    )
    period_s: float = Field(default=28800, gt=0, description="Length of a period, s.")
    window_s: float = Field(
        default=7200, gt=0, description="Arrivals of a period fall at random in its first window_s."
    )
    interarrival_s: Range | None = Field(
        default=None, description="Instead of per_period: time between consecutive arrivals."
    )
    first_number: int = Field(
        default=11, ge=0, description="Workpiece ids are WP<number>, from it."
    )

    @model_validator(mode="after")
    def _one_rule(self) -> Arrivals:
        if (self.per_period is None) == (self.interarrival_s is None):
            raise ValueError("give exactly one of per_period and interarrival_s")
        if self.interarrival_s is not None and self.interarrival_s.min <= 0:
            raise ValueError("interarrival_s must be positive")
        if self.window_s > self.period_s:
            raise ValueError("window_s must not exceed period_s")
        return self


class Sizes(_Model):
    """Workpieces are cylinders lying along x."""

    length_mm: Range = Field(default=Range(min=800, max=2600), description="Length.")
    diameter_mm: Range = Field(default=Range(min=300, max=700), description="Diameter.")

    @model_validator(mode="after")
    def _long_enough(self) -> Sizes:
        if self.length_mm.min < 800:
            raise ValueError("the shortest workpiece is 800 mm (paper 4.1: theta = delta = 800)")
        if self.diameter_mm.min <= 0:
            raise ValueError("diameters must be positive")
        return self


class Stop(_Model):
    """One station on a route and how long the workpiece stays there."""

    kind: Literal["yard", "furnace", "forging", "exit"] = Field(description="Kind of place.")
    dwell_s: Range = Field(
        default=Range(min=0, max=0), description="Time the workpiece rests there."
    )


class Route(_Model):
    """A workpiece's itinerary after it arrives in the yard; the last stop is the exit."""

    name: str = Field(min_length=1, description="Route name.")
    weight: float = Field(default=1.0, gt=0, description="Relative chance a workpiece takes it.")
    arrival_dwell_s: Range = Field(
        default=Range(min=60, max=600), description="Rest in the yard after arriving."
    )
    stops: tuple[Stop, ...] = Field(min_length=1, description="Stations in order.")

    @model_validator(mode="after")
    def _ends_at_exit(self) -> Route:
        if self.stops[-1].kind != "exit":
            raise ValueError("a route ends with a stop of kind 'exit' (dispatch)")
        if any(stop.kind == "exit" for stop in self.stops[:-1]):
            raise ValueError("only the last stop of a route is the exit")
        for before, after in zip(self.stops, self.stops[1:], strict=False):
            if before.kind == after.kind and before.kind != "furnace":
                raise ValueError(f"two '{before.kind}' stops in a row")
        return self


class Places(_Model):
    """Where workpieces rest, laid out from the site's regions."""

    yard_y_mm: tuple[float, ...] = Field(
        default=(4000, 8500, 13000), min_length=1, description="Rows of yard places along y."
    )
    yard_spacing_x_mm: float = Field(
        default=6000, gt=0, description="Distance between yard places along x."
    )
    furnace_slots: int = Field(default=2, ge=1, description="Workpieces a furnace holds.")
    furnace_depth_mm: float = Field(
        default=2500, gt=0, description="How far behind the door line a furnace place is."
    )
    forging_surface_mm: float = Field(default=900, ge=0, description="Height of the anvil.")


class Thermal(_Model):
    """Newtonian heating and cooling: dT/dt = -(T - T_env) / tau."""

    ambient_c: float = Field(default=30, description="Shop air temperature.")
    furnace_c: Range = Field(
        default=Range(min=1180, max=1280), description="A furnace's set point (drawn per furnace)."
    )
    heating_tau_s: float = Field(default=400, gt=0, description="Time constant inside a furnace.")
    cooling_tau_s_per_mm: float = Field(
        default=2.5, gt=0, description="Cooling time constant per mm of diameter (thick = slow)."
    )


class CameraSpec(_Model):
    """One true camera of the twin: a pinhole at a position aimed at a target."""

    id: str = Field(min_length=1, description="Camera id (matches the site's).")
    role: Literal["longitudinal", "transverse"] = Field(description="Paper 3.1.")
    position_mm: Point3 = Field(description="Optical centre in the floorplan frame.")
    target_mm: Point3 = Field(description="A point on the optical axis.")
    horizontal_fov_deg: float = Field(gt=1, lt=179, description="Horizontal field of view.")
    distortion: tuple[float, float, float, float, float] = Field(
        default=(0.0, 0.0, 0.0, 0.0, 0.0), description="OpenCV order (k1, k2, p1, p2, k3)."
    )
    width: int = Field(default=640, gt=0, description="Frame width, px.")
    height: int = Field(default=480, gt=0, description="Frame height, px.")
    fps: float = Field(default=1.0, gt=0, description="Frames per second.")

    def pinhole(self) -> PinholeCamera:
        return PinholeCamera.looking_at(
            self.id,
            self.role,
            self.position_mm,
            self.target_mm,
            self.horizontal_fov_deg,
            self.width,
            self.height,
            self.distortion,
        )


class CameraLayout(_Model):
    """The cameras (Fig. 5); the renderer reads this."""

    cameras: tuple[CameraSpec, ...] = Field(min_length=1, description="Every camera.")


class Occluder(_Model):
    """A static box between camera and cranes (a column, a hanging ladle)."""

    min_mm: Point3 = Field(description="Lowest corner (x, y, z).")
    max_mm: Point3 = Field(description="Highest corner (x, y, z).")


class Realism(_Model):
    """Image degradations a plant's CCTV has; the renderer reads this."""

    sensor_noise_sigma: NonNegative = Field(default=3.0, description="Gaussian noise, grey levels.")
    jpeg_quality: int = Field(default=75, ge=1, le=100, description="Compression quality.")
    flicker_amplitude: NonNegative = Field(
        default=0.03, description="Frame-to-frame brightness jitter (fraction)."
    )
    lighting_drift_amplitude: NonNegative = Field(
        default=0.10, description="Slow brightness change over the day (fraction)."
    )
    lighting_drift_period_s: float = Field(
        default=7200, gt=0, description="Period of the lighting drift."
    )
    glare_strength: NonNegative = Field(default=0.5, description="Bloom around hot metal (0-1).")
    smoke_density: NonNegative = Field(default=0.2, description="Smoke and steam opacity (0-1).")
    smoke_plumes: int = Field(default=3, ge=0, description="Drifting smoke plumes.")
    vibration_px: NonNegative = Field(default=0.5, description="Camera shake, px (std).")
    occluders: tuple[Occluder, ...] = Field(default=(), description="Static occluding boxes.")


class CameraWindow(_Model):
    """A span of time in which one camera misbehaves."""

    camera: str = Field(min_length=1, description="Camera id.")
    start_s: NonNegative = Field(description="Seconds after the scenario start.")
    duration_s: float = Field(gt=0, description="Length of the window.")


class Faults(_Model):
    """Camera faults; the renderer reads this."""

    dropouts: tuple[CameraWindow, ...] = Field(default=(), description="No frames at all.")
    frozen: tuple[CameraWindow, ...] = Field(default=(), description="The last frame repeats.")


class Scenario(_Model):
    """One scenario file."""

    name: str = Field(min_length=1, description="Scenario name.")
    description: str = Field(default="", description="What the scenario shows.")
    site: str | None = Field(
        default=None, description="Site file path; absent: the paper's shop (backend.sites)."
    )
    start_time: UtcTime = Field(
        default=datetime(2024, 10, 1, 6, 0, tzinfo=UTC), description="Simulated start, UTC."
    )
    duration_s: float = Field(gt=0, description="Default simulated length, s.")
    fps: float = Field(default=1.0, gt=0, description="Simulation steps per second.")
    cranes: Cranes = Field(default=Cranes(), description="Crane drives and work split.")
    handling: Handling = Field(default=Handling(), description="Grasp and release timings.")
    pauses: Pauses = Field(default=Pauses(), description="Stops with no handling.")
    doors: Doors = Field(default=Doors(), description="Furnace doors.")
    arrivals: Arrivals = Field(description="Workpiece arrivals.")
    sizes: Sizes = Field(default=Sizes(), description="Workpiece sizes.")
    routes: tuple[Route, ...] = Field(min_length=1, description="Itineraries.")
    places: Places = Field(default=Places(), description="Resting places.")
    thermal: Thermal = Field(default=Thermal(), description="Heating and cooling.")
    camera_layout: CameraLayout = Field(description="The cameras.")
    realism: Realism = Field(default=Realism(), description="Image degradations.")
    faults: Faults = Field(default=Faults(), description="Camera faults.")

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
        for camera in self.camera_layout.cameras:
            ratio = self.fps / camera.fps
            if camera.fps > self.fps or abs(ratio - round(ratio)) > 1e-9:
                raise ValueError(
                    f"camera {camera.id} at {camera.fps:g} FPS: the scenario's fps "
                    f"({self.fps:g}) must be a whole multiple of every camera's"
                )
        return self


def site_for(scenario: Scenario) -> Site:
    """The site a scenario runs on: its ``site`` file, or the paper's shop."""
    if scenario.site is None:
        return default_site()
    path = Path(scenario.site)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"site {path}: cannot read: {exc.strerror or exc}") from exc
    try:
        return parse_site(text, source=str(path))
    except SiteError as exc:
        raise ScenarioError(str(exc)) from exc


def builtin_scenarios() -> tuple[str, ...]:
    return tuple(sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml")))


def parse_scenario(text: str, source: str = "<scenario>") -> Scenario:
    """Parse and validate a scenario; errors name the source, line and field."""
    try:
        root, data = load_mapping(text, source, "a scenario file")
    except DocumentError as exc:
        raise ScenarioError(str(exc)) from exc
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(validation_messages(exc, root, source)) from exc


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A built-in scenario by name (``paper``, ``demo``) or a scenario file by path."""
    path = Path(name_or_path)
    if path.suffix not in (".yaml", ".yml"):
        builtin = SCENARIO_DIR / f"{name_or_path}.yaml"
        if not builtin.is_file():
            known = ", ".join(builtin_scenarios())
            raise ScenarioError(f"no built-in scenario {name_or_path!r} (known: {known})")
        path = builtin
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    return parse_scenario(text, source=str(path))
