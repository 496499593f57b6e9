"""Small fact builders for the store's tests: times are seconds after a fixed shift start."""

from __future__ import annotations

from collections.abc import Iterable
from datetime import UTC, datetime, timedelta

from backend.domain.events import (
    Activity,
    ActivityObserved,
    CranePosition,
    Fact,
    WorkpieceDispatched,
    WorkpieceRegistered,
)

START = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)


def at(seconds: float) -> datetime:
    return START + timedelta(seconds=seconds)


def registered(workpiece: str, seconds: float = 0.0, x: float = 20_000.0) -> WorkpieceRegistered:
    return WorkpieceRegistered(time=at(seconds), workpiece=workpiece, x=x, y=8_000.0)


def observed(
    seconds: float, crane: str = "crane-1", activity: Activity = "grasp", x: float = 20_000.0
) -> ActivityObserved:
    return ActivityObserved(
        time=at(seconds), crane=crane, activity=activity, x=x, y=8_000.0, z=0.0, confidence=0.9
    )


def dispatched(workpiece: str, seconds: float) -> WorkpieceDispatched:
    return WorkpieceDispatched(time=at(seconds), workpiece=workpiece)


def position(seconds: float, crane: str = "crane-1", x: float = 20_000.0) -> CranePosition:
    return CranePosition(time=at(seconds), crane=crane, x=x, y=8_000.0, z=6_500.0)


def workpieces(count: int, first_second: float = 0.0) -> list[WorkpieceRegistered]:
    """``count`` distinct registrations, one a second."""
    return [registered(f"WP{i}", first_second + i) for i in range(count)]


def registered_workpieces(facts: Iterable[Fact]) -> list[str]:
    """The workpieces that the registrations among ``facts`` name, in order."""
    return [fact.workpiece for fact in facts if isinstance(fact, WorkpieceRegistered)]
