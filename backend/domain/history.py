"""What the log says about one workpiece or crane over time: filters, residences, carries.

Pure helpers for the history endpoints and the live stream (issue 6, items 2 and 8). Their
input is what the projection derives (Table 1, made exact in DESIGN.md): the derived events of a
fact, in the fold's (time, position) order. A workpiece *rests* from the event that puts it
down (``Incoming``, ``Release``, ``RecoverIdle``) to the event that takes it up or out
(``Grasp``, ``RecoverHolding``, ``Outgoing``): the residence intervals of the paper's Fig. 12
Gantt. It is *carried* from ``Grasp`` / ``RecoverHolding`` to ``Release`` / ``RecoverIdle`` /
``Outgoing``; the crane's telemetry between those instants is its trajectory (principle 3).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import TypeVar

from backend.domain.events import DerivedEvent, Fact
from backend.domain.site import Site

_PUT_DOWN = frozenset({"Incoming", "Release", "RecoverIdle"})
_TAKEN_UP = frozenset({"Grasp", "RecoverHolding"})


def fact_crane(fact: Fact) -> str | None:
    """The crane a recorded fact names, if any."""
    crane: str | None = getattr(fact, "crane", None)
    return crane


def fact_workpiece(fact: Fact) -> str | None:
    """The workpiece a recorded fact names, if any (a grasp primitive names none: its
    workpiece is only known from the ``Grasp`` it derives)."""
    workpiece: str | None = getattr(fact, "workpiece", None)
    return workpiece


@dataclass(frozen=True, slots=True)
class Subjects:
    """The cranes and workpieces a fact and its derived events concern."""

    cranes: frozenset[str] = frozenset()
    workpieces: frozenset[str] = frozenset()


def subjects(fact: Fact, derived: Iterable[DerivedEvent]) -> Subjects:
    cranes: set[str] = set()
    workpieces: set[str] = set()
    crane, workpiece = fact_crane(fact), fact_workpiece(fact)
    if crane is not None:
        cranes.add(crane)
    if workpiece is not None:
        workpieces.add(workpiece)
    for event in derived:
        if event.crane is not None:
            cranes.add(event.crane)
        if event.workpiece is not None:
            workpieces.add(event.workpiece)
    return Subjects(frozenset(cranes), frozenset(workpieces))


@dataclass(frozen=True, slots=True)
class EventFilter:
    """Which logged facts a reader asks for; empty fields match everything.

    ``types`` names recorded fact types (``ActivityObserved``...) or derived types (``Grasp``...):
    a fact matches if it is of one of them or derived one of them. ``crane`` and ``workpiece``
    match the fact's own fields or those of its derived events (a grasp primitive concerns the
    workpiece its ``Grasp`` names). ``since`` and ``until`` bound the fact's floor time.
    """

    types: frozenset[str] = frozenset()
    crane: str | None = None
    workpiece: str | None = None
    since: datetime | None = None
    until: datetime | None = None

    @property
    def empty(self) -> bool:
        return (
            not self.types
            and self.crane is None
            and self.workpiece is None
            and (self.since is None and self.until is None)
        )

    @property
    def needs_derived(self) -> bool:
        """Whether matching needs the derived events (else the fact alone decides)."""
        return bool(self.types) or self.crane is not None or self.workpiece is not None

    def matches(self, fact: Fact, derived: Sequence[DerivedEvent]) -> bool:
        if self.since is not None and fact.time < self.since:
            return False
        if self.until is not None and fact.time > self.until:
            return False
        if (
            self.types
            and fact.type not in self.types
            and not any(event.type in self.types for event in derived)
        ):
            return False
        if self.crane is not None or self.workpiece is not None:
            concerned = subjects(fact, derived)
            if self.crane is not None and self.crane not in concerned.cranes:
                return False
            if self.workpiece is not None and self.workpiece not in concerned.workpieces:
                return False
        return True


@dataclass(frozen=True, slots=True)
class Residence:
    """A workpiece at rest in one place: from its put-down to its take-up (``to`` None while
    it still rests there, at the end of the events given)."""

    region: str | None
    x: float | None
    y: float | None
    start: datetime
    end: datetime | None
    began_by: str
    """The derived event type that put it down: Incoming, Release or RecoverIdle."""
    ended_by: str | None

    @property
    def duration_s(self) -> float | None:
        return None if self.end is None else (self.end - self.start).total_seconds()


@dataclass(frozen=True, slots=True)
class Carry:
    """A workpiece held by a crane: from its take-up to its put-down (``end`` None while it is
    still carried)."""

    crane: str
    start: datetime
    end: datetime | None
    began_by: str
    ended_by: str | None

    @property
    def duration_s(self) -> float | None:
        return None if self.end is None else (self.end - self.start).total_seconds()


@dataclass(slots=True)
class WorkpieceLife:
    """A workpiece's residences and carries, in time order."""

    residences: list[Residence] = field(default_factory=list)
    carries: list[Carry] = field(default_factory=list)


def workpiece_life(events: Iterable[DerivedEvent], workpiece: str, site: Site) -> WorkpieceLife:
    """Residences and carries of ``workpiece`` from derived events in the fold's order.

    Events about other workpieces are ignored. ``None`` and ``Fail`` change neither: a crane in
    Error still holds its workpiece (DESIGN.md: the coupling is suspended, not ended).
    """
    life = WorkpieceLife()
    resting: tuple[DerivedEvent, str | None] | None = None
    carried: DerivedEvent | None = None
    for event in events:
        if event.workpiece != workpiece:
            continue
        kind = event.type
        ends_rest = kind in _TAKEN_UP or kind == "Outgoing"
        if resting is not None and ends_rest:
            started, region = resting
            life.residences.append(
                Residence(
                    region, started.x, started.y, started.time, event.time, started.type, kind
                )
            )
            resting = None
        # A RecoverHolding by the crane already holding it continues the carry; by another
        # crane, it hands the workpiece over: the first carry ends there.
        if carried is not None and (
            kind in _PUT_DOWN
            or kind == "Outgoing"
            or (kind in _TAKEN_UP and event.crane != carried.crane)
        ):
            assert carried.crane is not None
            life.carries.append(Carry(carried.crane, carried.time, event.time, carried.type, kind))
            carried = None
        if kind in _PUT_DOWN:
            region = None
            if event.x is not None and event.y is not None:
                found = site.region_at(event.x, event.y)
                region = found.name if found is not None else None
            resting = (event, region)
        elif kind in _TAKEN_UP and carried is None and event.crane is not None:
            carried = event
    if resting is not None:
        started, region = resting
        life.residences.append(
            Residence(region, started.x, started.y, started.time, None, started.type, None)
        )
    if carried is not None:
        assert carried.crane is not None
        life.carries.append(Carry(carried.crane, carried.time, None, carried.type, None))
    return life


_Point = TypeVar("_Point")


def downsample(points: Sequence[_Point], max_points: int) -> list[_Point]:
    """At most ``max_points`` of ``points``, evenly spread by index, first and last kept.

    Telemetry arrives at a steady rate (about 1 Hz), so even spacing by index is even spacing
    in time wherever the crane was seen; gaps (a camera offline) stay gaps.
    """
    if max_points < 1:
        raise ValueError("max_points must be at least 1")
    count = len(points)
    if count <= max_points:
        return list(points)
    if max_points == 1:
        return [points[-1]]
    step = (count - 1) / (max_points - 1)
    return [points[round(i * step)] for i in range(max_points)]
