"""Analytics on hand-built facts: residences, transits and utilization to the exact second.

The shop is the paper's (crane-1, crane-2, delta = 800 mm). One day's story, in seconds after
06:00 UTC: WP1 is registered in the yard (0), crane-1 takes it up (100) and puts it down at the
forging station (160); crane-2 grasps at an empty spot (200, Fail) and an operator recovers it
to Idle (260). The window ends at 400 s.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import pytest

from backend.domain.analytics import Residence, timeline, utilization
from backend.domain.events import (
    Activity,
    ActivityObserved,
    CranePosition,
    CraneRecovered,
    Fact,
    WorkpieceRegistered,
)
from backend.domain.periods import Period, periods
from backend.domain.projection import fold
from backend.sites import default_site

SITE = default_site()
START = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)
UNTIL = START + timedelta(seconds=400)
YARD = (20_000.0, 8_000.0)
FORGING = (62_000.0, 17_000.0)
FURNACE_1 = (6_000.0, 20_000.0)


def at(seconds: float) -> datetime:
    return START + timedelta(seconds=seconds)


def activity(
    seconds: float, crane: str, kind: Activity, where: tuple[float, float]
) -> ActivityObserved:
    return ActivityObserved(
        time=at(seconds), crane=crane, activity=kind, x=where[0], y=where[1], z=0.0
    )


def story() -> list[Fact]:
    return [
        WorkpieceRegistered(time=at(0), workpiece="WP1", x=YARD[0], y=YARD[1]),
        activity(100, "crane-1", "grasp", YARD),
        activity(160, "crane-1", "release", FORGING),
        activity(200, "crane-2", "grasp", (5_000.0, 5_000.0)),
        CraneRecovered(time=at(260), crane="crane-2", to="idle", reason="nothing there"),
    ]


def whole() -> list[Period]:
    return [Period("range", "range", START, UNTIL)]


def test_a_workpiece_rests_in_the_yard_then_at_the_forging_station_still_resting() -> None:
    line = timeline(story(), SITE, UNTIL)

    assert line.residences == [
        Residence("WP1", "yard", "yard", *YARD, at(0), at(100), "Grasp"),
        Residence("WP1", "forging", "forging", *FORGING, at(160), None),
    ]
    assert [r.duration_s(UNTIL) for r in line.residences] == [100.0, 240.0]


def test_the_transit_between_two_residences_names_the_crane_and_both_regions() -> None:
    line = timeline(story(), SITE, UNTIL)

    (transit,) = line.transits
    assert (transit.crane, transit.from_region, transit.to_region) == ("crane-1", "yard", "forging")
    assert (transit.start, transit.end, transit.duration_s(UNTIL)) == (at(100), at(160), 60.0)


def test_a_workpiece_still_carried_has_an_open_transit() -> None:
    line = timeline(story()[:2], SITE, at(130))

    (transit,) = line.transits
    assert transit.end is None
    assert transit.duration_s(at(130)) == 30.0
    assert line.residences[-1].end == at(100)


def test_utilization_over_the_range_counts_operations_and_splits_the_time_exactly() -> None:
    line = timeline(story(), SITE, UNTIL)

    crane_1, crane_2 = utilization(line, whole(), ("crane-1", "crane-2"))

    assert (crane_1.operations, crane_1.grasps, crane_1.releases) == (2, 1, 1)
    assert (crane_1.holding_s, crane_1.idle_s, crane_1.error_s) == (60.0, 340.0, 0.0)
    assert crane_1.busy_s == 60.0
    assert crane_1.utilization == pytest.approx(60.0 / 400.0)
    assert (crane_2.operations, crane_2.fails, crane_2.recoveries) == (0, 1, 1)
    assert (crane_2.holding_s, crane_2.idle_s, crane_2.error_s) == (0.0, 340.0, 60.0)


def test_an_idle_crane_travelling_by_telemetry_is_busy_moving_empty() -> None:
    line = timeline(story(), SITE, UNTIL)
    track = [
        CranePosition(time=at(300 + s), crane="crane-1", x=30_000.0 + 1_000.0 * s, y=8_000.0, z=0.0)
        for s in range(3)
    ] + [
        # 100 mm in 1 s: below the moving speed, standing still with localization drift
        CranePosition(time=at(303), crane="crane-1", x=32_100.0, y=8_000.0, z=0.0),
        # 30 s later and far away: a gap in the telemetry, not counted as a move
        CranePosition(time=at(333), crane="crane-1", x=50_000.0, y=8_000.0, z=0.0),
    ]

    (crane_1,) = utilization(line, whole(), ("crane-1",), {"crane-1": track})

    assert crane_1.moving_empty_s == 2.0
    assert (crane_1.holding_s, crane_1.idle_s, crane_1.busy_s) == (60.0, 338.0, 62.0)
    assert crane_1.telemetry_samples == 5


def test_movement_while_holding_is_holding_not_moving_empty() -> None:
    line = timeline(story(), SITE, UNTIL)
    track = [
        CranePosition(time=at(120 + s), crane="crane-1", x=30_000.0 + 1_000.0 * s, y=8_000.0, z=0.0)
        for s in range(5)
    ]

    (crane_1,) = utilization(line, whole(), ("crane-1",), {"crane-1": track})

    assert (crane_1.moving_empty_s, crane_1.holding_s) == (0.0, 60.0)


def test_periods_split_the_time_and_an_event_on_a_boundary_counts_in_the_later_one() -> None:
    line = timeline(story(), SITE, UNTIL)
    halves = [Period("shift", "a", START, at(200)), Period("shift", "b", at(200), UNTIL)]

    rows = utilization(line, halves, ("crane-1", "crane-2"))

    first_1, first_2, second_1, second_2 = rows
    assert (first_1.period.label, first_1.crane, first_2.crane) == ("a", "crane-1", "crane-2")
    assert (first_1.operations, first_1.holding_s, first_1.idle_s) == (2, 60.0, 140.0)
    assert (first_2.fails, first_2.error_s) == (0, 0.0)
    assert (second_2.fails, second_2.recoveries, second_2.error_s, second_2.idle_s) == (
        1,
        1,
        60.0,
        140.0,
    )
    assert second_1.operations == 0
    assert sum(r.holding_s + r.idle_s + r.error_s + r.moving_empty_s for r in rows) == 800.0


def test_starting_from_a_snapshot_gives_the_same_residences_as_folding_from_the_start() -> None:
    facts = story()
    snapshot = fold(facts[:2], SITE).state  # WP1 carried by crane-1 since 100 s

    resumed = timeline(facts[2:], SITE, UNTIL, initial=snapshot)
    full = timeline(facts, SITE, UNTIL)

    since, until = at(120), UNTIL
    assert resumed.residences_between(since, until) == full.residences_between(since, until)
    assert [(t.start, t.end, t.to_region) for t in resumed.transits] == [
        (at(100), at(160), "forging")
    ]
    assert utilization(resumed, [Period("range", "r", since, until)], ("crane-1",)) == utilization(
        full, [Period("range", "r", since, until)], ("crane-1",)
    )


def test_residences_between_leaves_out_those_that_ended_before_the_window() -> None:
    line = timeline(story(), SITE, UNTIL)

    assert [r.region for r in line.residences_between(at(100), UNTIL)] == ["forging"]
    assert [r.region for r in line.residences_between(at(0), at(50))] == ["yard"]
    assert line.residences_between(at(101), at(150)) == []


def test_a_release_in_the_exit_region_ends_the_transit_there_and_leaves_no_residence() -> None:
    facts: list[Fact] = [
        WorkpieceRegistered(time=at(0), workpiece="WP2", x=FURNACE_1[0], y=FURNACE_1[1]),
        activity(10, "crane-2", "grasp", FURNACE_1),
        activity(70, "crane-2", "release", (62_000.0, 2_000.0)),
    ]

    line = timeline(facts, SITE, UNTIL)

    assert [(r.region, r.end, r.ended_by) for r in line.residences] == [
        ("furnace-1", at(10), "Grasp")
    ]
    assert [(t.from_region, t.to_region) for t in line.transits] == [("furnace-1", "exit")]


def test_a_recovery_to_holding_ends_the_residence_and_counts_as_a_recovery() -> None:
    facts: list[Fact] = [
        WorkpieceRegistered(time=at(0), workpiece="WP3", x=YARD[0], y=YARD[1]),
        activity(50, "crane-1", "release", YARD),  # release while Idle: Fail
        CraneRecovered(time=at(80), crane="crane-1", to="holding", workpiece="WP3"),
    ]

    line = timeline(facts, SITE, UNTIL)
    (crane_1,) = utilization(line, whole(), ("crane-1",))

    assert [(r.end, r.ended_by) for r in line.residences] == [(at(80), "RecoverHolding")]
    assert (crane_1.operations, crane_1.recoveries, crane_1.fails) == (0, 1, 1)
    assert (crane_1.idle_s, crane_1.error_s, crane_1.holding_s) == (50.0, 30.0, 320.0)


def test_no_facts_a_whole_idle_window() -> None:
    line = timeline([], SITE, UNTIL)

    rows = utilization(line, periods(START, UNTIL, "range"), SITE.crane_ids)

    assert line.residences == []
    assert line.transits == []
    assert [(r.idle_s, r.operations, r.utilization) for r in rows] == [(400.0, 0, 0.0)] * 2
