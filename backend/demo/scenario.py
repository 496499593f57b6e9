"""A small built-in shift for the first demo: the paper's WP11 route (Fig. 11) and two more.

Two cranes share one set of rails, so the script keeps crane-1 west of crane-2 at all times.

This is a scripted feed of recorded facts, not perception: it stands in for the pipeline until
the twin's cameras drive the demo (issue 5). It is still honest about timing: cranes travel at
1 m/s with their hoists at 150 mm/s, stop to grasp (about 60 s), release (about 40 s) or wait
with a load (a ``none`` stop), and each ``ActivityObserved`` is emitted when the crane moves
again, as the real activity proposal closes only then (the paper's 16.9 s of latency), while
crane telemetry goes out every second.

``cycle(n)`` returns one cycle as a timeline of emissions in emission order; a cycle ends with
every workpiece dispatched, so cycles can repeat forever with fresh workpiece ids.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import datetime, timedelta

from backend.domain.events import (
    Activity,
    ActivityObserved,
    CranePosition,
    Fact,
    WorkpieceDispatched,
    WorkpieceRegistered,
)

TRAVEL_MM_S = 1000.0
HOIST_MM_S = 150.0
TRAVEL_Z_MM = 4000.0
GRIP_Z_MM = 900.0
Point = tuple[float, float]

YARD_A: Point = (15000.0, 6000.0)
YARD_B: Point = (30000.0, 5000.0)
YARD_C: Point = (42000.0, 8000.0)
FURNACE_1: Point = (6000.0, 19500.0)
FORGING: Point = (62000.0, 17000.0)
EXIT: Point = (63000.0, 2000.0)
YARD_EAST: Point = (55000.0, 5000.0)
PARKING_EAST: Point = (66000.0, 8000.0)


@dataclass(frozen=True, slots=True)
class Emission:
    """``fact`` becomes known ``at_s`` seconds into the cycle (its ``time`` may be earlier)."""

    at_s: float
    fact: Fact
    telemetry: bool = False


@dataclass
class _Crane:
    """Builds one crane's movements second by second, collecting emissions as it goes."""

    crane_id: str
    origin: datetime
    x: float
    y: float
    z: float = TRAVEL_Z_MM
    clock_s: float = 0.0
    out: list[Emission] = field(default_factory=list)

    def _tick(self) -> None:
        self.clock_s += 1.0
        position = CranePosition(
            time=self.origin + timedelta(seconds=self.clock_s),
            crane=self.crane_id,
            x=round(self.x, 1),
            y=round(self.y, 1),
            z=round(self.z, 1),
        )
        self.out.append(Emission(self.clock_s, position, telemetry=True))

    def wait(self, seconds: float) -> None:
        for _ in range(int(seconds)):
            self._tick()

    def travel(self, target: Point) -> None:
        tx, ty = target
        distance = math.hypot(tx - self.x, ty - self.y)
        steps = max(1, math.ceil(distance / TRAVEL_MM_S))
        sx, sy = (tx - self.x) / steps, (ty - self.y) / steps
        for _ in range(steps):
            self.x, self.y = self.x + sx, self.y + sy
            self._tick()

    def _hoist(self, target_z: float) -> None:
        steps = max(1, math.ceil(abs(target_z - self.z) / HOIST_MM_S))
        dz = (target_z - self.z) / steps
        for _ in range(steps):
            self.z += dz
            self._tick()

    def handle(self, activity: Activity, dwell_s: float = 12.0) -> None:
        """Lower, close or open the tongs (or just wait), lift; report when moving again."""
        start = self.clock_s
        if activity == "none":
            self.wait(dwell_s + 2 * (TRAVEL_Z_MM - GRIP_Z_MM) / HOIST_MM_S)
        else:
            self._hoist(GRIP_Z_MM)
            self.wait(dwell_s)
            self._hoist(TRAVEL_Z_MM)
        instant = start + (self.clock_s - start) / 2
        observed = ActivityObserved(
            time=self.origin + timedelta(seconds=instant),
            crane=self.crane_id,
            activity=activity,
            x=round(self.x, 1),
            y=round(self.y, 1),
            z=GRIP_Z_MM if activity != "none" else TRAVEL_Z_MM,
            confidence=0.97,
        )
        # The proposal closes at the first step of motion; the fact is known one second later.
        self.out.append(Emission(self.clock_s + 1.0, observed))

    def idle_until(self, seconds: float) -> None:
        self.wait(max(0.0, seconds - self.clock_s))


def cycle(number: int, origin: datetime) -> list[Emission]:
    """One demo cycle starting at ``origin``; workpieces are named WP{number}1 .. WP{number}3."""
    wp = [f"WP{number}{i}" for i in (1, 2, 3)]

    def at(seconds: float) -> datetime:
        return origin + timedelta(seconds=seconds)

    registrations = [
        Emission(0.0, WorkpieceRegistered(time=at(0), workpiece=wp[0], x=YARD_A[0], y=YARD_A[1])),
        Emission(0.0, WorkpieceRegistered(time=at(0), workpiece=wp[1], x=YARD_B[0], y=YARD_B[1])),
        Emission(0.0, WorkpieceRegistered(time=at(0), workpiece=wp[2], x=YARD_C[0], y=YARD_C[1])),
    ]
    one = _Crane("crane-1", origin, 10000.0, 11000.0)
    two = _Crane("crane-2", origin, 52000.0, 11000.0)

    # crane-1, the western crane: WP11 from the yard into furnace 1, a loaded stop on the way.
    one.wait(5)
    one.travel(YARD_A)
    one.handle("grasp")
    one.travel((10000.0, 12000.0))
    one.handle("none", dwell_s=20)
    one.travel(FURNACE_1)
    one.handle("release")
    one.travel((20000.0, 11000.0))
    one.idle_until(420)
    # ... and, heated, from furnace 1 to the forging station (the paper's Fig. 11).
    one.travel(FURNACE_1)
    one.handle("grasp")
    one.travel(FORGING)
    one.handle("release")
    one.travel((50000.0, 11000.0))

    # crane-2, east of crane-1 on the shared rails: WP12 from the yard out through the exit,
    # WP13 to the east end of the yard, then it parks clear of the forging station.
    two.wait(30)
    two.travel(YARD_B)
    two.handle("grasp")
    two.travel(EXIT)
    two.handle("release")  # released in the exit: the projection derives Outgoing
    two.travel((60000.0, 9000.0))
    two.idle_until(240)
    two.travel(YARD_C)
    two.handle("grasp")
    two.travel(YARD_EAST)
    two.handle("release")
    two.travel(PARKING_EAST)

    end = max(one.clock_s, two.clock_s) + 30
    one.idle_until(end)
    two.idle_until(end)
    dispatches = [
        Emission(end, WorkpieceDispatched(time=at(end), workpiece=wp[0])),
        Emission(end, WorkpieceDispatched(time=at(end), workpiece=wp[2])),
    ]
    timeline = registrations + one.out + two.out + dispatches
    return sorted(timeline, key=lambda e: e.at_s)
