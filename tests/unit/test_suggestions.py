"""Recovery suggestions (backend/domain/suggestions.py): for each way a crane falls into Error,
the correction an operator should see first, and the evidence it names.

Each case folds a few facts on the paper's shop (delta = theta = 800 mm) into a state where
crane-1 is in Error, then asks ``suggest`` for that (state, facts) pair, as the API and a twin
measurement do. Times are seconds after a fixed start.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import pytest

from backend.domain.events import (
    Activity,
    ActivityObserved,
    CraneFailed,
    CranePosition,
    CraneRecovered,
    Fact,
    WorkpieceRegistered,
)
from backend.domain.fsm import check
from backend.domain.projection import fold
from backend.domain.state import ShopState
from backend.domain.suggestions import Recovery, Suggestion, stops, suggest
from backend.sites import default_site

SITE = default_site()
START = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)


def at(seconds: float) -> datetime:
    return START + timedelta(seconds=seconds)


def register(seconds: float, piece: str, x: float, y: float = 8_000.0) -> WorkpieceRegistered:
    return WorkpieceRegistered(time=at(seconds), workpiece=piece, x=x, y=y)


def observe(
    seconds: float,
    activity: Activity,
    x: float,
    y: float = 8_000.0,
    confidence: float | None = 0.9,
    crane: str = "crane-1",
) -> ActivityObserved:
    return ActivityObserved(
        time=at(seconds),
        crane=crane,
        activity=activity,
        x=x,
        y=y,
        z=7_000.0,
        confidence=confidence,
    )


def telemetry(seconds: float, x: float, y: float = 8_000.0) -> CranePosition:
    return CranePosition(time=at(seconds), crane="crane-1", x=x, y=y, z=7_000.0)


def suggestions_for(
    facts: list[Fact], positions: list[CranePosition] | None = None
) -> tuple[ShopState, list[Suggestion]]:
    state = fold(facts, SITE).state
    assert state.crane("crane-1").status == "Error", "the case must leave crane-1 in Error"
    return state, suggest(state, facts, "crane-1", SITE.thresholds, positions or [], SITE)


# -- the first suggestion, case by case ------------------------------------------------------

GRASP_BESIDE_WP14: list[Fact] = [
    register(0, "WP14", 20_000.0),
    register(1, "WP15", 26_000.0),
    observe(10, "grasp", 20_320.0 + 800.0),  # WP14 is 1 120 mm away: beyond delta
]

GRASP_BEFORE_FURNACE_3: list[Fact] = [
    register(0, "WP21", 28_000.0, 21_000.0),  # inside furnace-3 (y 17-22.8 m), deep in
    observe(10, "grasp", 28_500.0, 15_500.0),  # the crane stands 1.5 m before its door line
]

# fmt: off
FIRST: list[tuple[str, list[Fact], str, Recovery]] = [
    ("grasp beside a workpiece: it was that workpiece, its place was off",
     GRASP_BESIDE_WP14, "nearest-workpiece", Recovery("holding", "WP14")),
    ("the same grasp, barely believed: a false detection",
     [*GRASP_BESIDE_WP14[:2], observe(10, "grasp", 21_120.0, confidence=0.2)],
     "false-detection", Recovery("idle")),
    ("a grasp before a furnace's door: the piece inside, wherever it was recorded in it",
     GRASP_BEFORE_FURNACE_3, "nearest-workpiece", Recovery("holding", "WP21")),
    ("a grasp with nothing within metres: not that workpiece",
     [register(0, "WP14", 20_000.0), observe(10, "grasp", 25_000.0)],
     "false-detection", Recovery("idle")),
    ("a release while Idle: the grasp before it was missed, the crane is empty now",
     [register(0, "WP14", 20_000.0), observe(10, "release", 30_000.0)],
     "missed-grasp", Recovery("idle")),
    ("a release while Idle over a workpiece, barely believed: still a false detection first",
     [register(0, "WP14", 20_000.0), observe(10, "release", 20_100.0, confidence=0.4)],
     "false-detection", Recovery("idle")),
    ("a grasp while Holding, after a stop elsewhere: the release there was missed",
     [register(0, "WP5", 10_000.0), observe(10, "grasp", 10_000.0),
      observe(40, "none", 30_000.0), observe(70, "grasp", 45_000.0)],
     "missed-release", Recovery("idle", x=30_000.0, y=8_000.0)),
    ("a grasp while Holding, barely believed: back to holding",
     [register(0, "WP5", 10_000.0), observe(10, "grasp", 10_000.0),
      observe(70, "grasp", 45_000.0, confidence=0.1)],
     "false-detection", Recovery("holding", "WP5")),
    ("a manual Fail of an idle crane: undo it",
     [CraneFailed(time=at(5), crane="crane-1", reason="looks stuck")],
     "before-fail", Recovery("idle")),
    ("a later release while in Error holding WP5: put down there",
     [register(0, "WP5", 10_000.0), observe(10, "grasp", 10_000.0),
      CraneFailed(time=at(20), crane="crane-1", reason="odd swing"),
      observe(50, "release", 40_000.0)],
     "release", Recovery("idle", x=40_000.0, y=8_000.0)),
]
# fmt: on


@pytest.mark.parametrize(
    ("case", "facts", "hypothesis", "recovery"), FIRST, ids=[case for case, *_ in FIRST]
)
def test_the_first_suggestion_is_the_likeliest_correction(
    case: str, facts: list[Fact], hypothesis: str, recovery: Recovery
) -> None:
    _, found = suggestions_for(facts)

    assert (found[0].hypothesis, found[0].recovery) == (hypothesis, recovery)


@pytest.mark.parametrize(
    ("case", "facts"), [(c, f) for c, f, *_ in FIRST], ids=[c for c, *_ in FIRST]
)
def test_every_suggestion_is_one_the_fsm_accepts_and_scores_sum_to_one(
    case: str, facts: list[Fact]
) -> None:
    state, found = suggestions_for(facts)

    assert found
    for suggestion in found:
        r = suggestion.recovery
        recovery = CraneRecovered(
            time=at(1_000), crane="crane-1", to=r.to, workpiece=r.workpiece, x=r.x, y=r.y
        )
        assert check(state, recovery) is None, suggestion
    assert sum(s.score for s in found) == pytest.approx(1.0)
    assert [s.score for s in found] == sorted((s.score for s in found), reverse=True)
    assert len({s.recovery for s in found}) == len(found), "one suggestion per correction"


# -- evidence and ranking ---------------------------------------------------------------------


def test_the_grasp_suggestion_names_the_workpiece_its_distance_and_the_confidence() -> None:
    _, found = suggestions_for(GRASP_BESIDE_WP14)
    first = found[0]

    assert first.distance_mm == pytest.approx(1_120.0)
    assert first.confidence == 0.9
    assert "WP14" in first.summary
    assert "1120 mm" in first.summary
    assert any("grasp with no workpiece within 800 mm" in line for line in first.evidence)
    assert any("confidence 0.90" in line for line in first.evidence)


def test_a_piece_in_a_furnace_counts_from_the_furnace_and_the_evidence_says_so() -> None:
    state, found = suggestions_for(GRASP_BEFORE_FURNACE_3)
    first = found[0]
    assert first.distance_mm == 0.0  # 1.5 m before the door: within the crane's reach
    assert any("WP21 lies in furnace-3" in line for line in first.evidence)
    # Without the site's regions the piece is 5.5 m away: a false detection is likelier.
    bare = suggest(state, GRASP_BEFORE_FURNACE_3, "crane-1", SITE.thresholds)
    assert bare[0].hypothesis == "false-detection"


def test_farther_workpieces_rank_below_nearer_ones() -> None:
    facts: list[Fact] = [
        register(0, "WP-far", 23_000.0),
        register(1, "WP-near", 21_000.0),
        observe(10, "grasp", 20_000.0),
    ]
    _, found = suggestions_for(facts)

    holding = [s.recovery.workpiece for s in found if s.recovery.to == "holding"]
    assert holding == ["WP-near", "WP-far"]


def test_a_release_while_idle_over_a_workpiece_offers_holding_it_second() -> None:
    facts: list[Fact] = [
        register(0, "WP14", 20_000.0),
        observe(10, "release", 20_100.0, confidence=0.4),
    ]
    _, found = suggestions_for(facts)

    assert [(s.hypothesis, s.recovery) for s in found] == [
        ("false-detection", Recovery("idle")),
        ("misread-grasp", Recovery("holding", "WP14")),
    ]
    assert any("also consistent with" in line for line in found[0].evidence)


def test_a_missed_release_is_put_down_at_the_last_telemetry_stop_before_the_grasp() -> None:
    facts: list[Fact] = [
        register(0, "WP5", 10_000.0),
        observe(10, "grasp", 10_000.0),
        observe(70, "grasp", 45_000.0),
    ]
    # The crane drives off, stands at (30 000, 8 000) for 10 s, drives on to the grasp.
    positions = [telemetry(20 + s, 10_000.0 + 2_000.0 * s) for s in range(10)]
    positions += [telemetry(30 + s, 30_000.0 + (s % 2) * 50.0) for s in range(11)]
    positions += [telemetry(41 + s, 32_000.0 + 2_000.0 * s) for s in range(7)]
    _, found = suggestions_for(facts, positions)

    first = found[0]
    assert first.hypothesis == "missed-release"
    assert first.recovery.x == pytest.approx(30_022.7, abs=1.0)
    assert first.recovery.y == pytest.approx(8_000.0)
    assert any("telemetry" in line for line in first.evidence)


def test_a_missed_release_without_a_known_stop_puts_the_workpiece_at_its_last_place() -> None:
    facts: list[Fact] = [
        register(0, "WP5", 10_000.0),
        observe(10, "grasp", 10_000.0),
        observe(70, "grasp", 45_000.0),
    ]
    _, found = suggestions_for(facts)

    assert found[0].recovery == Recovery("idle")


def test_a_manual_fail_while_holding_offers_undoing_it_then_putting_down_where_it_is() -> None:
    facts: list[Fact] = [
        register(0, "WP5", 10_000.0),
        observe(10, "grasp", 10_000.0),
        CraneFailed(time=at(20), crane="crane-1", reason="dropped?"),
    ]
    _, found = suggestions_for(facts, [telemetry(25, 12_000.0)])

    assert [(s.hypothesis, s.recovery) for s in found] == [
        ("before-fail", Recovery("holding", "WP5")),
        ("put-down", Recovery("idle", x=12_000.0, y=8_000.0)),
    ]


def test_other_cranes_facts_are_not_evidence() -> None:
    facts: list[Fact] = [
        *GRASP_BESIDE_WP14,
        observe(11, "release", 21_000.0, confidence=0.99, crane="crane-2"),
    ]
    _, found = suggestions_for(facts)

    assert found[0].hypothesis == "nearest-workpiece"


def test_a_crane_not_in_error_gets_no_suggestions() -> None:
    facts: list[Fact] = [register(0, "WP14", 20_000.0), observe(10, "grasp", 20_100.0)]
    state = fold(facts, SITE).state

    assert suggest(state, facts, "crane-1", SITE.thresholds) == []
    assert suggest(state, [], "crane-2", SITE.thresholds) == []


# -- stops ------------------------------------------------------------------------------------

# fmt: off
STOPS: list[tuple[str, list[CranePosition], list[tuple[float, float]]]] = [
    ("no telemetry",                     [],                                            []),
    ("one position is no interval",      [telemetry(0, 100.0)],                         []),
    ("standing 2 s is too short",        [telemetry(s, 100.0) for s in range(3)],       []),
    ("standing 5 s",                     [telemetry(s, 100.0) for s in range(6)],       [(0, 5)]),
    ("moving on every step",             [telemetry(s, 1_000.0 * s) for s in range(9)], []),
    ("a gap in telemetry ends the stop", [telemetry(s, 100.0) for s in (0, 1, 2, 9, 12)] +
                                         [telemetry(s, 100.0) for s in (10, 11)],       [(9, 12)]),
]
# fmt: on


@pytest.mark.parametrize(("case", "positions", "expected"), STOPS, ids=[c for c, *_ in STOPS])
def test_stops_are_the_stationary_intervals_of_telemetry(
    case: str, positions: list[CranePosition], expected: list[tuple[float, float]]
) -> None:
    found = stops(positions, SITE.thresholds.theta_mm)

    assert [(s.start, s.end) for s in found] == [(at(a), at(b)) for a, b in expected]
