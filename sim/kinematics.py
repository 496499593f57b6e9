"""Crane kinematics: time-optimal rest-to-rest motions of the bridge, trolley and hoist.

An overhead crane (paper section 4.1: two cranes serving a yard, five furnaces and a forging
station) has three independent drives: the bridge along x, the trolley along y and the hoist in
z, each limited by a top speed and an acceleration. The fastest rest-to-rest move of one drive
over a distance d is the bang-coast-bang profile:

- *trapezoidal* when d >= v^2 / a: accelerate for v / a seconds, cruise, decelerate;
  duration d / v + v / a;
- *triangular* when it is shorter: accelerate half way, decelerate the other half, never reaching
  the top speed; duration 2 sqrt(d / a).

A crane move (``CraneMove``) is what an operator does between two handling places: hoist the
tongs to the travel height, run bridge and trolley together (each on its own time-optimal
profile, the move ending when the slower one arrives), then lower to the target height. Every
motion here is a pure value that can be sampled at any time ``t`` (seconds from its start);
before the start it is at its origin and after its end at its target. These trajectories are
what the twin's cameras see and what the proposal stage of eq. 4 reads as moving or stationary.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

Point3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class AxisLimits:
    """One drive's limits: top speed (mm/s) and acceleration = deceleration (mm/s^2)."""

    max_speed_mm_s: float
    max_accel_mm_s2: float

    def __post_init__(self) -> None:
        if not (self.max_speed_mm_s > 0 and self.max_accel_mm_s2 > 0):
            raise ValueError("speed and acceleration limits must be positive")


@dataclass(frozen=True)
class AxisProfile:
    """The time-optimal rest-to-rest move of one drive from ``start_mm`` to ``end_mm``."""

    start_mm: float
    end_mm: float
    limits: AxisLimits

    @cached_property
    def distance_mm(self) -> float:
        return abs(self.end_mm - self.start_mm)

    @cached_property
    def peak_speed_mm_s(self) -> float:
        """The top speed actually reached: the limit, or sqrt(a d) for a triangular move."""
        v, a = self.limits.max_speed_mm_s, self.limits.max_accel_mm_s2
        return min(v, math.sqrt(a * self.distance_mm))

    @cached_property
    def ramp_s(self) -> float:
        """Time spent accelerating (and, again, decelerating)."""
        return self.peak_speed_mm_s / self.limits.max_accel_mm_s2

    @cached_property
    def duration_s(self) -> float:
        if self.distance_mm == 0.0:
            return 0.0
        cruise_mm = self.distance_mm - self.peak_speed_mm_s * self.ramp_s
        return 2 * self.ramp_s + max(0.0, cruise_mm) / self.peak_speed_mm_s

    def travelled_mm(self, t: float) -> float:
        """Distance covered after ``t`` seconds (0 before the start, the distance after the end)."""
        d, a = self.distance_mm, self.limits.max_accel_mm_s2
        if t <= 0.0 or d == 0.0:
            return 0.0
        total, ramp, peak = self.duration_s, self.ramp_s, self.peak_speed_mm_s
        if t >= total:
            return d
        if t < ramp:
            return 0.5 * a * t * t
        if t <= total - ramp:
            return 0.5 * peak * ramp + peak * (t - ramp)
        left = total - t
        return d - 0.5 * a * left * left

    def position_mm(self, t: float) -> float:
        sign = 1.0 if self.end_mm >= self.start_mm else -1.0
        return self.start_mm + sign * self.travelled_mm(t)

    def speed_mm_s(self, t: float) -> float:
        """Signed speed at ``t``."""
        if t <= 0.0 or t >= self.duration_s:
            return 0.0
        a, total = self.limits.max_accel_mm_s2, self.duration_s
        magnitude = min(a * t, self.peak_speed_mm_s, a * (total - t))
        return magnitude if self.end_mm >= self.start_mm else -magnitude


@dataclass(frozen=True, slots=True)
class CraneLimits:
    """The three drives of an overhead crane."""

    bridge: AxisLimits
    trolley: AxisLimits
    hoist: AxisLimits


@dataclass(frozen=True)
class CraneMove:
    """Hoist to ``travel_z_mm``, run bridge and trolley together, lower to the target height.

    Points are the crane's representative point (x = bridge, y = trolley, z = tong tips). The
    hoist phases are skipped when there is nothing to hoist; with no horizontal distance the
    move is a single hoist motion from the start height to the target height.
    """

    start: Point3
    end: Point3
    travel_z_mm: float
    limits: CraneLimits

    @cached_property
    def _horizontal(self) -> bool:
        return (self.start[0], self.start[1]) != (self.end[0], self.end[1])

    @cached_property
    def lift(self) -> AxisProfile:
        target = self.travel_z_mm if self._horizontal else self.end[2]
        return AxisProfile(self.start[2], target, self.limits.hoist)

    @cached_property
    def bridge(self) -> AxisProfile:
        return AxisProfile(self.start[0], self.end[0], self.limits.bridge)

    @cached_property
    def trolley(self) -> AxisProfile:
        return AxisProfile(self.start[1], self.end[1], self.limits.trolley)

    @cached_property
    def lower(self) -> AxisProfile:
        origin = self.travel_z_mm if self._horizontal else self.end[2]
        return AxisProfile(origin, self.end[2], self.limits.hoist)

    @cached_property
    def travel_s(self) -> float:
        return max(self.bridge.duration_s, self.trolley.duration_s)

    @cached_property
    def duration_s(self) -> float:
        return self.lift.duration_s + self.travel_s + self.lower.duration_s

    def at(self, t: float) -> Point3:
        """The representative point ``t`` seconds after the move started."""
        lift_s = self.lift.duration_s
        if t <= lift_s:
            return (self.start[0], self.start[1], self.lift.position_mm(t))
        t_travel = t - lift_s
        z = self.lift.end_mm
        if t_travel <= self.travel_s:
            return (self.bridge.position_mm(t_travel), self.trolley.position_mm(t_travel), z)
        return (self.end[0], self.end[1], self.lower.position_mm(t_travel - self.travel_s))


def max_step_displacement_mm(move: CraneMove, step_s: float) -> float:
    """The largest 3D displacement between consecutive samples ``step_s`` apart (from t = 0).

    The proposal stage (eq. 4) sees a move as motion only if this exceeds theta.
    """
    count = math.ceil(move.duration_s / step_s) + 1
    largest = 0.0
    previous = move.at(0.0)
    for k in range(1, count + 1):
        current = move.at(k * step_s)
        largest = max(largest, math.dist(previous, current))
        previous = current
    return largest
