"""A synthetic year of a busy forging shop, as the recorded facts perfect perception would log.

Workpieces arrive in the yard (``WorkpieceRegistered``), and the site's two cranes carry each
one yard -> furnace (heating) -> forging station -> yard (cooling) -> exit, where the release
dispatches it (``Outgoing``); about one in five is instead dispatched from the yard by an
operator (``WorkpieceDispatched``). Each move is a grasp and a release (``ActivityObserved``)
at rest places ("slots") laid out on a grid inside the default site's region polygons, at most
one workpiece per slot at a time and slots 2.5 m apart, so that every grasp finds exactly its
workpiece within delta. Cranes also pause without handling (``none`` primitives), now and then
misread a pause as a grasp while holding (a ``Fail``, recovered by an operator to Holding),
and are sometimes put into Error by an operator and recovered to Idle.

Facts come out in the order a store would receive them: by time plus a perception latency
(5 to 30 s for primitives), so log positions are not quite in time order, as in production.
Deterministic for a seed. The crane rails are not modelled (the two cranes may pass).
"""

from __future__ import annotations

import heapq
import math
import random
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta

from backend.domain.events import (
    Activity,
    ActivityObserved,
    CraneFailed,
    CraneRecovered,
    Fact,
    WorkpieceDispatched,
    WorkpieceRegistered,
)
from backend.domain.site import Region, Site

YEAR_START = datetime(2025, 1, 1, tzinfo=UTC)
YEAR_S = 365 * 24 * 3600.0
FACTS_PER_WORKPIECE = 11.5  # a little under this generator's mean (11.85): sizes the arrivals
SLOT_SPACING_MM = 2500.0
CRANE_SPEED_MM_S = 800.0
HANDLING_S = 25.0
NEVER = math.inf

# Residence times (seconds), uniform between the bounds.
WAIT_IN_YARD_S = (120.0, 1200.0)
HEATING_S = (3600.0, 3 * 3600.0)
FORGING_S = (600.0, 1800.0)
COOLING_S = (3600.0, 4 * 3600.0)

# Workpieces move yard -> furnace -> forging -> yard -> exit.
ROUTE = ("furnace", "forging", "yard", "exit")
RESIDENCE_S = (HEATING_S, FORGING_S, COOLING_S)


@dataclass(slots=True)
class Slot:
    x: float
    y: float
    kind: str
    free_from: float = 0.0
    """When the slot is (or will be) empty: its occupant's departure, NEVER while unplanned."""


@dataclass(slots=True)
class CraneTimeline:
    crane: str
    free_at: float
    x: float
    y: float


def slots_of(site: Site) -> dict[str, list[Slot]]:
    """Rest places per region kind: a grid inside each region, owned by its smallest region."""
    slots: dict[str, list[Slot]] = {}
    for region in site.regions:
        for x, y in _grid(region):
            owner = site.region_at(x, y)
            if owner is not None and owner.name == region.name:
                slots.setdefault(region.kind, []).append(Slot(x, y, region.kind))
    return slots


def _grid(region: Region) -> list[tuple[float, float]]:
    xs = [p[0] for p in region.polygon]
    ys = [p[1] for p in region.polygon]
    margin = SLOT_SPACING_MM / 2
    points = []
    x = min(xs) + margin
    while x <= max(xs) - margin:
        y = min(ys) + margin
        while y <= max(ys) - margin:
            if region.contains(x, y):
                points.append((x, y))
            y += SLOT_SPACING_MM
        x += SLOT_SPACING_MM
    return points


class BusyYear:
    """Generates the facts; ``facts(count)`` returns ``count`` of them, spread over one year."""

    def __init__(self, site: Site, seed: int = 7) -> None:
        self.site = site
        self.random = random.Random(seed)
        self.slots = slots_of(site)
        if "yard" not in self.slots or "exit" not in self.slots:
            raise ValueError("the site needs yard and exit regions with room for slots")
        self.cranes = [
            CraneTimeline(crane.id, 0.0, 10_000.0 + 20_000.0 * i, 8_000.0)
            for i, crane in enumerate(site.cranes)
        ]
        self._out: list[tuple[float, int, Fact]] = []

    def facts(self, count: int) -> list[Fact]:
        workpieces = max(1, round(count / FACTS_PER_WORKPIECE))
        mean_gap_s = YEAR_S / workpieces
        # (ready time, tie-breaker, workpiece, stage, slot it rests in)
        tasks: list[tuple[float, int, str, int, Slot | None]] = []
        arrival = 0.0
        for number in range(workpieces):
            arrival += self.random.expovariate(1.0 / mean_gap_s)
            tasks.append((arrival, number, f"WP{number:06d}", -1, None))
        heapq.heapify(tasks)
        tie = workpieces
        while tasks:
            ready, _, piece, stage, slot = heapq.heappop(tasks)
            outcome = self._step(ready, piece, stage, slot)
            if outcome is not None:
                tie += 1
                next_ready, next_stage, next_slot = outcome
                heapq.heappush(tasks, (next_ready, tie, piece, next_stage, next_slot))
        self._out.sort(key=lambda item: (item[0], item[1]))
        # Arrivals are sized to overshoot a little; the year ends where the count is reached.
        return [fact for _, _, fact in self._out[:count]]

    # -- one step of one workpiece --------------------------------------------------------

    def _step(
        self, ready: float, piece: str, stage: int, slot: Slot | None
    ) -> tuple[float, int, Slot | None] | None:
        if stage == -1:
            return self._arrive(ready, piece)
        assert slot is not None
        target = ROUTE[stage]
        if target == "exit" and self.random.random() < 0.2:
            slot.free_from = ready
            self._log(
                ready, 1.0, WorkpieceDispatched(time=self._at(ready), workpiece=piece, by="mes")
            )
            return None
        placed = self._move(ready, piece, slot, target)
        if placed is None:
            return (ready + 300.0, stage, slot)  # no free place there yet: try again later
        released_at, destination = placed
        if target == "exit":
            return None
        low, high = RESIDENCE_S[stage]
        return (released_at + self.random.uniform(low, high), stage + 1, destination)

    def _arrive(self, ready: float, piece: str) -> tuple[float, int, Slot | None]:
        slot = self._free_slot("yard", ready)
        if slot is None:
            return (ready + 600.0, -1, None)
        slot.free_from = NEVER
        fact = WorkpieceRegistered(
            time=self._at(ready), workpiece=piece, x=slot.x, y=slot.y, z=0.0, by="mes"
        )
        self._log(ready, 1.0, fact)
        return (ready + self.random.uniform(*WAIT_IN_YARD_S), 0, slot)

    def _move(self, ready: float, piece: str, source: Slot, kind: str) -> tuple[float, Slot] | None:
        crane = min(self.cranes, key=lambda c: (c.free_at, c.crane))
        start = max(ready, crane.free_at)
        if self.random.random() < 0.001:
            start = self._operator_fails_idle_crane(crane, start)
        grasp_at = start + self._travel_s(crane.x, crane.y, source.x, source.y)
        destination = self._free_slot(kind, grasp_at)
        if destination is None:
            return None
        if self.random.random() < 0.5:  # a pause on the way, no handling
            pause_at = (start + grasp_at) / 2
            mid = ((crane.x + source.x) / 2, (crane.y + source.y) / 2)
            self._observe(crane.crane, pause_at, "none", *mid)
        self._observe(crane.crane, grasp_at, "grasp", source.x, source.y)
        source.free_from = grasp_at
        destination.free_from = NEVER
        release_at = grasp_at + self._travel_s(source.x, source.y, destination.x, destination.y)
        mid = ((source.x + destination.x) / 2, (source.y + destination.y) / 2)
        paused_at = (grasp_at + release_at) / 2
        if self.random.random() < 0.003:  # a pause misread as a grasp: Fail, then recovery
            self._observe(crane.crane, paused_at, "grasp", *mid)
            recovered_at = paused_at + self.random.uniform(60.0, 600.0)
            recovery = CraneRecovered(
                time=self._at(recovered_at),
                crane=crane.crane,
                to="holding",
                workpiece=piece,
                reason="misread pause",
                by="operator-1",
            )
            self._log(recovered_at, 2.0, recovery)
            release_at = recovered_at + HANDLING_S + 30.0
        elif self.random.random() < 0.3:
            self._observe(crane.crane, paused_at, "none", *mid)
        self._observe(crane.crane, release_at, "release", destination.x, destination.y)
        if kind == "exit":
            destination.free_from = release_at  # the release dispatches it at once
        crane.free_at = release_at + 15.0
        crane.x, crane.y = destination.x, destination.y
        return release_at, destination

    def _operator_fails_idle_crane(self, crane: CraneTimeline, at: float) -> float:
        failed = CraneFailed(time=self._at(at), crane=crane.crane, reason="inspection", by="op-2")
        self._log(at, 1.0, failed)
        back_at = at + self.random.uniform(300.0, 3600.0)
        recovered = CraneRecovered(time=self._at(back_at), crane=crane.crane, to="idle", by="op-2")
        self._log(back_at, 1.0, recovered)
        return back_at + 5.0

    # -- helpers ------------------------------------------------------------------------

    def _free_slot(self, kind: str, at: float) -> Slot | None:
        free = [slot for slot in self.slots[kind] if slot.free_from <= at]
        return self.random.choice(free) if free else None

    def _travel_s(self, x0: float, y0: float, x1: float, y1: float) -> float:
        return math.hypot(x1 - x0, y1 - y0) / CRANE_SPEED_MM_S + HANDLING_S

    def _observe(self, crane: str, at: float, activity: Activity, x: float, y: float) -> None:
        fact = ActivityObserved(
            time=self._at(at),
            crane=crane,
            activity=activity,
            x=round(x + self.random.uniform(-150.0, 150.0), 1),
            y=round(y + self.random.uniform(-150.0, 150.0), 1),
            z=0.0 if activity != "none" else 6_500.0,
            confidence=round(self.random.uniform(0.8, 1.0), 3),
        )
        self._log(at, self.random.uniform(5.0, 30.0), fact)

    def _log(self, at: float, latency_s: float, fact: Fact) -> None:
        self._out.append((at + latency_s, len(self._out), fact))

    @staticmethod
    def _at(seconds: float) -> datetime:
        return YEAR_START + timedelta(milliseconds=round(seconds * 1000.0))


def busy_year(site: Site, count: int = 1_000_000, seed: int = 7) -> list[Fact]:
    """``count`` facts of one year at the site, in the order a store would receive them."""
    return BusyYear(site, seed).facts(count)
