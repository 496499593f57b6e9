"""Where workpieces rest in the twin's shop: places laid out from the site's regions.

The paper's workflow (section 4.1, Fig. 5) moves each workpiece between the yard, the furnaces,
the forging station and, finally, the exit. A ``Place`` is one spot a workpiece can lie on: a
yard place on a grid below the furnaces, a slot behind a furnace door (the crane reaches in
through the opened door, which is why a furnace "temporarily shares the global coordinate
system", section 4.1), the forging anvil, an exit place. Places are at least 4 m apart, far more
than delta (800 mm, Algorithm 1), so a grasp can only ever find the workpiece it aims at.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

from backend.domain.site import FurnaceDoor, Region, Site
from sim.scenario import Scenario

PlaceKind = Literal["yard", "furnace", "forging", "exit"]


class LayoutError(ValueError):
    """The site and the scenario do not leave room for a place of some kind."""


@dataclass(frozen=True, slots=True)
class Place:
    """A spot a workpiece rests on; (x, y) is where its axis centre lies."""

    place_id: str
    kind: PlaceKind
    region: str
    x_mm: float
    y_mm: float
    surface_z_mm: float = 0.0
    """Height the workpiece lies on (the floor, the anvil)."""
    door: FurnaceDoor | None = None
    """The furnace door a crane must pass to reach the place."""
    approach_y_mm: float | None = None
    """Where along y a crane stops before reaching in (before a door, or in the aisle in front
    of the furnace line); None: it travels straight over the place."""


def layout_places(site: Site, scenario: Scenario) -> tuple[Place, ...]:
    """Every place of the shop: yard grid, furnace slots, forging anvil(s), exit places."""
    places = [*_yard(site, scenario), *_furnaces(site, scenario)]
    for region in site.regions:
        if region.kind == "forging":
            places.append(_forging(region, scenario))
        elif region.kind == "exit":
            places.append(_exit(region, scenario))
    aisle = _aisle_y(site, scenario)
    if aisle is not None:  # travel only in the aisle in front of the furnace line
        places = [
            p if p.door is not None or p.y_mm <= aisle else replace(p, approach_y_mm=aisle)
            for p in places
        ]
    for kind in ("yard", "furnace", "forging", "exit"):
        if not any(place.kind == kind for place in places):
            raise LayoutError(f"site {site.name!r} leaves no room for a {kind} place")
    return tuple(places)


def _aisle_y(site: Site, scenario: Scenario) -> float | None:
    """The y a crane travels at to pass the furnace fronts: just before the nearest door."""
    lines = [door.left[1] for door in site.furnace_doors]
    return min(lines) - scenario.doors.approach_mm if lines else None


def _reach(scenario: Scenario) -> tuple[float, float]:
    return scenario.cranes.rail_x_mm.min, scenario.cranes.rail_x_mm.max


def _yard(site: Site, scenario: Scenario) -> list[Place]:
    spec = scenario.places
    low, high = _reach(scenario)
    places = []
    column = 0
    x = low + spec.yard_spacing_x_mm
    while x <= high - spec.yard_spacing_x_mm:
        for row, y in enumerate(spec.yard_y_mm):
            region = site.region_at(x, y)
            if region is not None and region.kind == "yard":
                places.append(Place(f"yard-{column + 1}-{row + 1}", "yard", region.name, x, y))
        x += spec.yard_spacing_x_mm
        column += 1
    return places


def _furnaces(site: Site, scenario: Scenario) -> list[Place]:
    spec = scenario.places
    places = []
    for door in site.furnace_doors:
        (x0, door_y), (x1, _) = door.left, door.right
        region = next(r for r in site.regions if r.name == door.furnace)
        inside = 1.0 if region.contains((x0 + x1) / 2, door_y + 1.0) else -1.0
        y = door_y + inside * spec.furnace_depth_mm
        approach = door_y - inside * scenario.doors.approach_mm
        width = abs(x1 - x0)
        for slot in range(spec.furnace_slots):
            x = min(x0, x1) + width * (slot + 0.5) / spec.furnace_slots
            name = f"{door.furnace}-{slot + 1}"
            places.append(Place(name, "furnace", region.name, x, y, 0, door, approach))
    return places


def _clamped_centre(region: Region, scenario: Scenario) -> tuple[float, float]:
    """The region's centre, pulled along x into the part of it every crane could reach."""
    xs = [p[0] for p in region.polygon]
    ys = [p[1] for p in region.polygon]
    low, high = _reach(scenario)
    margin = scenario.cranes.min_separation_mm
    x = min(max((min(xs) + max(xs)) / 2, low + margin), high - margin)
    x = min(max(x, min(xs) + 1000), max(xs) - 1000)
    return x, (min(ys) + max(ys)) / 2


def _forging(region: Region, scenario: Scenario) -> Place:
    x, y = _clamped_centre(region, scenario)
    return Place(
        f"{region.name}-anvil", "forging", region.name, x, y, scenario.places.forging_surface_mm
    )


def _exit(region: Region, scenario: Scenario) -> Place:
    x, y = _clamped_centre(region, scenario)
    return Place(f"{region.name}-1", "exit", region.name, x, y)
