"""Crane programs of the twin: how an operator moves one workpiece, parks or gets out of the way.

A job (paper section 4.1: every transfer between yard, furnace, forging station and exit is a
crane job, one workpiece per crane at a time) is planned in full when it is assigned, so the
rails can be reserved for its whole path (``sim.rails``):

1. travel empty (hoist up to the travel height, bridge and trolley together), perhaps with an
   *idle wait* on the way; at a furnace, stop before the door until it is open, then reach in;
2. **grasp**: open the tongs, align, lower with the tongs open, close them, lift;
3. travel loaded, perhaps with a *loaded stop* on the way, reaching into a furnace as above;
4. **release**: align, lower, open the tongs, lift.

The handling instant (the ground truth's t_act, eq. 5) is the moment the tongs *finish closing*
for a grasp and *finish opening* for a release: the step at which the workpiece changes hands.

The proposal stage (eq. 4) cuts a crane's trajectory into stationary intervals wherever it moves
more than theta in a step. So that every interval holds at most one handling, as the paper's
classifier assumes, a travel between two handlings that would never move more than theta per
step (a short hop: the trolley alone, at 0.5 m/s, never does) swings the bridge aside through a
*clearing point* first, as an operator clears a load from the place it stood.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from sim.crane_agent import Act, Hold, Instruction, Move, Tongs, Wait
from sim.kinematics import CraneLimits, CraneMove, Point3, max_step_displacement_mm
from sim.places import Place
from sim.scenario import Range, Scenario, ScenarioError

CLEARING_MM = 8000.0
"""How far the bridge swings aside on a hop too short to register as motion."""


def draw(rng: np.random.Generator, interval: Range) -> float:
    return (
        float(rng.uniform(interval.min, interval.max))
        if interval.max > interval.min
        else interval.min
    )


def _pause(
    rng: np.random.Generator, probability: float, length: Range
) -> tuple[float, float] | None:
    """A pause on a travel, drawn: (fraction of the way, seconds), or None."""
    happens = rng.random() < probability
    fraction, seconds = float(rng.uniform(0.3, 0.7)), draw(rng, length)
    return (fraction, seconds) if happens else None


@dataclass(frozen=True, slots=True)
class Handlers:
    """What a program does to the shop at its instants (the scheduler supplies them)."""

    grasp: Callable[[], None]
    release: Callable[[], None]
    open_door: Callable[[str], None]
    close_door: Callable[[str], None]
    door_open: Callable[[str], bool]


class Planner:
    """Plans crane paths on the step grid with the scenario's timings and the rng's draws."""

    def __init__(
        self, scenario: Scenario, limits: CraneLimits, step_s: float, theta_mm: float
    ) -> None:
        self.scenario = scenario
        self.limits = limits
        self.step_s = step_s
        self.theta_mm = theta_mm
        self.travel_z = scenario.cranes.travel_height_mm

    def registers_as_motion(self, start: Point3, end: Point3) -> bool:
        move = CraneMove(start, end, self.travel_z, self.limits)
        return max_step_displacement_mm(move, self.step_s) > self.theta_mm * 1.05

    def above(self, place: Place) -> Point3:
        """Where the crane stands before reaching in: over the place, or before its door."""
        y = place.y_mm if place.approach_y_mm is None else place.approach_y_mm
        return (place.x_mm, y, self.travel_z)

    def travel_points(
        self,
        start: Point3,
        end: Point3,
        reach: tuple[float, float],
        pause: tuple[float, float] | None = None,
    ) -> list[tuple[Point3, float]]:
        """Waypoints (and the pause to make at each) from ``start`` to ``end``, ``end`` last.

        A hop that would not register as motion goes through a clearing point; a long travel
        may pause once, ``pause = (fraction of the way, seconds)``, if both halves still
        register as motion.
        """
        if not self.registers_as_motion(start, end):
            clearing = self._clearing_point(start, end, reach)
            return [(clearing, 0.0), (end, 0.0)]
        if pause is not None:
            fraction, seconds = pause
            stop = (
                start[0] + fraction * (end[0] - start[0]),
                start[1] + fraction * (end[1] - start[1]),
                self.travel_z,
            )
            if self.registers_as_motion(start, stop) and self.registers_as_motion(stop, end):
                return [(stop, seconds), (end, 0.0)]
        return [(end, 0.0)]

    def _clearing_point(self, start: Point3, end: Point3, reach: tuple[float, float]) -> Point3:
        y = (start[1] + end[1]) / 2
        for direction in (1.0, -1.0):
            x = (
                max(start[0], end[0]) + CLEARING_MM
                if direction > 0
                else min(start[0], end[0]) - CLEARING_MM
            )
            if reach[0] <= x <= reach[1]:
                return (x, y, self.travel_z)
        raise ScenarioError("the crane's reach is too short to clear a hop")  # pragma: no cover

    def job(
        self,
        start: Point3,
        source: Place,
        target: Place,
        diameter_mm: float,
        reach: tuple[float, float],
        handlers: Handlers,
        rng: np.random.Generator,
    ) -> tuple[list[Instruction], list[Point3]]:
        """The instructions of one transfer and every point it visits (for the reservation)."""
        pauses, handling = self.scenario.pauses, self.scenario.handling
        idle = _pause(rng, pauses.idle_wait_probability, pauses.idle_wait_s)
        loaded = _pause(rng, pauses.loaded_stop_probability, pauses.loaded_stop_s)
        first = self.travel_points(start, self.above(source), reach, idle)
        second = self.travel_points(self.above(source), self.above(target), reach, loaded)
        open_mm = diameter_mm + handling.tong_clearance_mm
        timings = {
            "open": draw(rng, handling.tong_open_s),
            "close": draw(rng, handling.tong_close_s),
            "grasp_align": draw(rng, handling.grasp_align_s),
            "release_align": draw(rng, handling.release_align_s),
        }
        out: list[Instruction] = []
        out += self._travel(first, source, handlers, "idle-wait")
        out += self._reach_in(source, handlers)
        out += [
            Tongs(open_mm, timings["open"], "grasp"),
            Hold(timings["grasp_align"], "grasp"),
            Move(self._grip_point(source, diameter_mm), "grasp"),
            Tongs(diameter_mm, timings["close"], "grasp"),
            Act(handlers.grasp),
            Move(self._over(source), "grasp"),
        ]
        out += self._reach_out(source, handlers)
        out += self._travel(second, target, handlers, "loaded-stop")
        out += self._reach_in(target, handlers)
        out += [
            Hold(timings["release_align"], "release"),
            Move(self._grip_point(target, diameter_mm), "release"),
            Tongs(open_mm, timings["open"], "release"),
            Act(handlers.release),
            Move(self._over(target), "release"),
        ]
        out += self._reach_out(target, handlers)
        points = [start, *(p for p, _ in first), *(p for p, _ in second)]
        points += [self._over(source), self._over(target)]
        return out, points

    def _over(self, place: Place) -> Point3:
        return (place.x_mm, place.y_mm, self.travel_z)

    def _grip_point(self, place: Place, diameter_mm: float) -> Point3:
        """The tong tips at the workpiece's axis: the representative point at a handling."""
        return (place.x_mm, place.y_mm, place.surface_z_mm + diameter_mm / 2)

    def _travel(
        self, points: list[tuple[Point3, float]], place: Place, handlers: Handlers, pause: str
    ) -> Iterator[Instruction]:
        if place.door is not None:
            door = place.door.id
            yield Act(lambda: handlers.open_door(door))
        for point, seconds in points:
            yield Move(point, "travel", self.travel_z)
            if seconds > 0:
                yield Hold(seconds, pause)

    def _reach_in(self, place: Place, handlers: Handlers) -> Iterator[Instruction]:
        if place.door is not None:
            door = place.door.id
            yield Wait(lambda: handlers.door_open(door), "door-wait")
        if place.approach_y_mm is not None:
            yield Move(self._over(place), "reach-in", self.travel_z)

    def _reach_out(self, place: Place, handlers: Handlers) -> Iterator[Instruction]:
        if place.approach_y_mm is not None:
            yield Move(self.above(place), "reach-out", self.travel_z)
        if place.door is not None:
            door = place.door.id
            yield Act(lambda: handlers.close_door(door))

    def park(
        self, start: Point3, home: Point3, reach: tuple[float, float]
    ) -> tuple[list[Instruction], list[Point3]]:
        """Drive back to the home position, clearing first if it is only a hop away."""
        if math.dist(start[:2], home[:2]) < 1.0:
            return [], [start]
        points = self.travel_points(start, home, reach)
        instructions: list[Instruction] = [Move(p, "travel", self.travel_z) for p, _ in points]
        return instructions, [start, *(p for p, _ in points)]
