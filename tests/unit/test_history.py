"""Residences, carries, filters and downsampling, from known fact sequences (no I/O)."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import pytest

from backend.domain.events import (
    ActivityObserved,
    CraneFailed,
    CraneRecovered,
    DerivedEvent,
    Fact,
    WorkpieceDispatched,
    WorkpieceRegistered,
)
from backend.domain.history import EventFilter, downsample, workpiece_life
from backend.domain.projection import fold
from backend.sites import default_site

SITE = default_site()
T0 = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)
FURNACE_1 = (6_000.0, 20_000.0)
FORGING = (62_000.0, 17_000.0)


def at(seconds: float) -> datetime:
    return T0 + timedelta(seconds=seconds)


def grasp(seconds: float, where: tuple[float, float], crane: str = "crane-1") -> ActivityObserved:
    x, y = where
    return ActivityObserved(time=at(seconds), crane=crane, activity="grasp", x=x, y=y, z=0.0)


def release(seconds: float, where: tuple[float, float], crane: str = "crane-1") -> ActivityObserved:
    x, y = where
    return ActivityObserved(time=at(seconds), crane=crane, activity="release", x=x, y=y, z=0.0)


def derived_of(facts: list[Fact]) -> list[DerivedEvent]:
    return fold(facts, SITE).derived


def test_a_workpiece_rests_between_put_down_and_take_up() -> None:
    facts: list[Fact] = [
        WorkpieceRegistered(time=at(0), workpiece="WP1", x=FURNACE_1[0], y=FURNACE_1[1]),
        grasp(60, FURNACE_1),
        release(120, FORGING),
        grasp(300, FORGING),
        release(360, FURNACE_1),
    ]
    life = workpiece_life(derived_of(facts), "WP1", SITE)

    rests = [(r.region, r.start, r.end, r.duration_s) for r in life.residences]
    assert rests == [
        ("furnace-1", at(0), at(60), 60.0),
        ("forging", at(120), at(300), 180.0),
        ("furnace-1", at(360), None, None),
    ]
    assert [(c.crane, c.start, c.end, c.duration_s) for c in life.carries] == [
        ("crane-1", at(60), at(120), 60.0),
        ("crane-1", at(300), at(360), 60.0),
    ]


def test_a_failed_crane_keeps_carrying_until_its_recovery_puts_the_piece_down() -> None:
    facts: list[Fact] = [
        WorkpieceRegistered(time=at(0), workpiece="WP1", x=FURNACE_1[0], y=FURNACE_1[1]),
        grasp(10, FURNACE_1),
        CraneFailed(time=at(20), crane="crane-1", reason="missed release"),
        CraneRecovered(time=at(50), crane="crane-1", to="idle", x=FORGING[0], y=FORGING[1]),
        WorkpieceDispatched(time=at(90), workpiece="WP1"),
    ]
    life = workpiece_life(derived_of(facts), "WP1", SITE)

    assert [(c.start, c.end, c.ended_by) for c in life.carries] == [(at(10), at(50), "RecoverIdle")]
    assert [(r.region, r.start, r.end, r.ended_by) for r in life.residences] == [
        ("furnace-1", at(0), at(10), "Grasp"),
        ("forging", at(50), at(90), "Outgoing"),
    ]


def test_other_workpieces_do_not_change_a_history() -> None:
    facts: list[Fact] = [
        WorkpieceRegistered(time=at(0), workpiece="WP1", x=FURNACE_1[0], y=FURNACE_1[1]),
        WorkpieceRegistered(time=at(1), workpiece="WP2", x=FORGING[0], y=FORGING[1]),
        grasp(5, FORGING),
    ]
    life = workpiece_life(derived_of(facts), "WP1", SITE)

    assert [(r.region, r.end) for r in life.residences] == [("furnace-1", None)]
    assert life.carries == []


def test_a_filter_matches_derived_types_and_the_workpiece_a_grasp_names() -> None:
    registered = WorkpieceRegistered(time=at(0), workpiece="WP1", x=FURNACE_1[0], y=FURNACE_1[1])
    taken = grasp(60, FURNACE_1)
    result = fold([registered, taken], SITE)
    grasp_events = [e for e in result.derived if e.type == "Grasp"]

    assert EventFilter(frozenset({"Grasp"})).matches(taken, grasp_events)
    assert not EventFilter(frozenset({"Grasp"})).matches(registered, [])
    assert EventFilter(workpiece="WP1").matches(taken, grasp_events)
    assert not EventFilter(workpiece="WP1").matches(taken, [])
    assert not EventFilter(crane="crane-2").matches(taken, grasp_events)
    assert not EventFilter(since=at(61)).matches(taken, grasp_events)
    assert EventFilter(since=at(60), until=at(60)).matches(taken, grasp_events)
    assert EventFilter().empty


@pytest.mark.parametrize(
    ("count", "max_points", "expected"),
    [
        (0, 5, []),
        (3, 5, [0, 1, 2]),
        (5, 5, [0, 1, 2, 3, 4]),
        (11, 3, [0, 5, 10]),
        (10, 4, [0, 3, 6, 9]),
        (10, 1, [9]),
    ],
    ids=["empty", "fewer", "exact", "odd", "even", "one"],
)
def test_downsampling_spreads_points_evenly_and_keeps_the_ends(
    count: int, max_points: int, expected: list[int]
) -> None:
    assert downsample(list(range(count)), max_points) == expected


def test_downsampling_to_nothing_is_refused() -> None:
    with pytest.raises(ValueError, match="max_points"):
        downsample([1, 2], 0)
