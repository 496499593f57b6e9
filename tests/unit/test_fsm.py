"""The coupled FSMs: every row of the paper's Table 1 and every branch of Algorithm 1.

Each test starts from the paper's shop (two cranes, delta = 800 mm), folds a few facts and
checks the derived events and the resulting states. Times are seconds after a fixed start.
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
    WorkpieceDispatched,
    WorkpieceRegistered,
)
from backend.domain.fsm import Rejected, ShopState, apply, check
from backend.domain.projection import fold
from backend.sites import default_site

SITE = default_site()
START = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)
YARD = (20000.0, 8000.0)
FORGING = (62000.0, 17000.0)
EXIT = (62000.0, 2000.0)


def at(seconds: float) -> datetime:
    return START + timedelta(seconds=seconds)


def register(seconds: float, piece: str, x: float, y: float) -> WorkpieceRegistered:
    return WorkpieceRegistered(time=at(seconds), workpiece=piece, x=x, y=y)


def observe(
    seconds: float, activity: Activity, x: float, y: float, crane: str = "crane-1", z: float = 900.0
) -> ActivityObserved:
    return ActivityObserved(
        time=at(seconds),
        crane=crane,
        activity=activity,
        x=x,
        y=y,
        z=z,
    )


def move(seconds: float, x: float, y: float, crane: str = "crane-1") -> CranePosition:
    return CranePosition(time=at(seconds), crane=crane, x=x, y=y, z=3000.0)


def run(*facts: Fact) -> tuple[ShopState, list[str]]:
    result = fold(facts, SITE)
    assert result.rejections == []
    return result.state, [event.type for event in result.derived]


def holding_wp11() -> list[Fact]:
    return [register(0, "WP11", *YARD), observe(10, "grasp", YARD[0] + 100, YARD[1] - 100)]


# --- Table 1, row by row -------------------------------------------------------------------


def test_incoming_initialises_a_placed_workpiece() -> None:
    state, events = run(register(0, "WP11", *YARD))
    assert events == ["Incoming"]
    piece = state.workpieces["WP11"]
    assert (piece.status, piece.x, piece.y, piece.z, piece.crane) == ("Placed", *YARD, 0.0, None)


def test_grasp_takes_idle_to_holding_and_placed_to_carried() -> None:
    state, events = run(*holding_wp11())
    assert events == ["Incoming", "Grasp"]
    assert state.cranes["crane-1"].status == "Holding"
    assert state.cranes["crane-1"].workpiece == "WP11"
    assert state.workpieces["WP11"].status == "Carried"
    assert state.workpieces["WP11"].crane == "crane-1"


def test_release_takes_holding_to_idle_and_carried_to_placed_at_the_crane() -> None:
    state, events = run(*holding_wp11(), observe(90, "release", *FORGING, z=1200.0))
    assert events[-1] == "Release"
    assert state.cranes["crane-1"].status == "Idle"
    assert state.cranes["crane-1"].workpiece is None
    piece = state.workpieces["WP11"]
    assert (piece.status, piece.x, piece.y, piece.z, piece.crane) == (
        "Placed",
        *FORGING,
        1200.0,
        None,
    )


@pytest.mark.parametrize("holding", [False, True], ids=["idle", "holding"])
def test_none_changes_nothing(holding: bool) -> None:
    before = [*holding_wp11()] if holding else [register(0, "WP11", *YARD)]
    without, _ = run(*before)
    state, events = run(*before, observe(50, "none", without.workpieces["WP11"].x, YARD[1]))
    assert events[-1] == "None"
    assert state.cranes["crane-1"].status == without.cranes["crane-1"].status
    assert state.workpieces["WP11"].status == without.workpieces["WP11"].status


def test_outgoing_terminates_a_carried_workpiece_and_frees_its_crane() -> None:
    state, events = run(*holding_wp11(), WorkpieceDispatched(time=at(20), workpiece="WP11"))
    assert events[-1] == "Outgoing"
    assert state.workpieces["WP11"].status == "Terminated"
    assert state.cranes["crane-1"].status == "Idle"
    assert state.cranes["crane-1"].workpiece is None


def test_outgoing_terminates_a_placed_workpiece() -> None:
    state, events = run(
        register(0, "WP11", *YARD), WorkpieceDispatched(time=at(5), workpiece="WP11")
    )
    assert events == ["Incoming", "Outgoing"]
    assert state.workpieces["WP11"].status == "Terminated"


@pytest.mark.parametrize(
    ("setup", "trigger"),
    [
        ([], observe(10, "release", *YARD)),
        (holding_wp11(), observe(30, "grasp", *FORGING)),
        ([], CraneFailed(time=at(10), crane="crane-1", reason="camera saw a swing")),
        (holding_wp11(), CraneFailed(time=at(30), crane="crane-1")),
    ],
    ids=["release-while-idle", "grasp-while-holding", "manual-from-idle", "manual-from-holding"],
)
def test_fail_takes_idle_or_holding_to_error_and_leaves_the_workpiece(
    setup: list[Fact], trigger: Fact
) -> None:
    before, _ = run(*setup)
    state, events = run(*setup, trigger)
    assert events[-1] == "Fail"
    assert state.cranes["crane-1"].status == "Error"
    assert state.cranes["crane-1"].error
    assert state.workpieces == before.workpieces


def test_recover_idle_takes_error_to_idle_and_puts_the_held_workpiece_down() -> None:
    facts = [*holding_wp11(), observe(30, "grasp", 30000, 9000)]
    state, events = run(
        *facts,
        CraneRecovered(
            time=at(60), crane="crane-1", to="idle", x=31000, y=9500, reason="missed release"
        ),
    )
    assert events[-2:] == ["Fail", "RecoverIdle"]
    assert state.cranes["crane-1"].status == "Idle"
    piece = state.workpieces["WP11"]
    assert (piece.status, piece.x, piece.y) == ("Placed", 31000, 9500)


def test_recover_idle_without_a_place_uses_the_last_valid_coordinates() -> None:
    facts = [*holding_wp11(), move(20, 30000, 9000), observe(30, "grasp", 30000, 9000)]
    state, _ = run(
        *facts, move(40, 50000, 5000), CraneRecovered(time=at(60), crane="crane-1", to="idle")
    )
    piece = state.workpieces["WP11"]
    assert (piece.status, piece.x, piece.y) == ("Placed", 30000, 9000)


def test_recover_holding_takes_error_to_holding_and_placed_to_carried() -> None:
    facts: list[Fact] = [register(0, "WP11", *YARD), observe(10, "release", *YARD)]
    state, events = run(
        *facts, CraneRecovered(time=at(20), crane="crane-1", to="holding", workpiece="WP11")
    )
    assert events[-1] == "RecoverHolding"
    assert state.cranes["crane-1"].status == "Holding"
    assert state.cranes["crane-1"].workpiece == "WP11"
    assert state.workpieces["WP11"].status == "Carried"
    assert state.workpieces["WP11"].crane == "crane-1"


def test_recover_holding_of_the_suspended_workpiece_resumes_the_coupling() -> None:
    facts = [*holding_wp11(), observe(30, "grasp", *YARD)]
    state, events = run(
        *facts,
        CraneRecovered(time=at(40), crane="crane-1", to="holding", workpiece="WP11"),
        move(50, 40000, 10000),
    )
    assert events[-1] == "RecoverHolding"
    assert (state.workpieces["WP11"].x, state.workpieces["WP11"].y) == (40000, 10000)


def test_derived_recoveries_name_the_workpiece_they_put_down_or_took_up() -> None:
    facts = [*holding_wp11(), observe(30, "grasp", *YARD)]
    result = fold([*facts, CraneRecovered(time=at(40), crane="crane-1", to="idle")], SITE)
    assert result.derived[-1].type == "RecoverIdle"
    assert result.derived[-1].workpiece == "WP11"


# --- Algorithm 1, branch by branch ------------------------------------------------------


def test_grasp_picks_the_nearest_placed_workpiece_within_delta() -> None:
    state, _ = run(
        register(0, "WP-far", YARD[0] + 700, YARD[1]),
        register(1, "WP-near", YARD[0] - 300, YARD[1]),
        observe(10, "grasp", *YARD),
    )
    assert state.cranes["crane-1"].workpiece == "WP-near"
    assert state.workpieces["WP-far"].status == "Placed"


def test_grasp_at_exactly_delta_reaches_the_workpiece() -> None:
    _state, events = run(register(0, "WP11", *YARD), observe(10, "grasp", YARD[0] + 800, YARD[1]))
    assert events[-1] == "Grasp"


def test_grasp_with_no_workpiece_within_delta_fails() -> None:
    state, events = run(register(0, "WP11", *YARD), observe(10, "grasp", YARD[0] + 801, YARD[1]))
    assert events[-1] == "Fail"
    assert state.cranes["crane-1"].status == "Error"
    assert state.workpieces["WP11"].status == "Placed"


def test_a_workpiece_carried_by_one_crane_cannot_be_grasped_by_the_other() -> None:
    state, events = run(*holding_wp11(), observe(20, "grasp", *YARD, crane="crane-2"))
    assert events[-1] == "Fail"
    assert state.cranes["crane-2"].status == "Error"
    assert state.workpieces["WP11"].crane == "crane-1"


@pytest.mark.parametrize("activity", ["grasp", "release"])
def test_any_grasp_or_release_while_in_error_fails_again(activity: Activity) -> None:
    state, events = run(observe(10, "release", *YARD), observe(20, activity, *YARD))
    assert events == ["Fail", "Fail"]
    assert state.cranes["crane-1"].status == "Error"


def test_none_while_in_error_stays_in_error() -> None:
    state, events = run(observe(10, "release", *YARD), observe(20, "none", *YARD))
    assert events == ["Fail", "None"]
    assert state.cranes["crane-1"].status == "Error"


def test_a_carried_workpiece_follows_its_crane() -> None:
    state, _ = run(*holding_wp11(), move(20, 30000, 10000))
    piece = state.workpieces["WP11"]
    assert (piece.x, piece.y, piece.z) == (30000, 10000, 3000)


def test_a_placed_workpiece_stays_where_it_was_put() -> None:
    state, _ = run(register(0, "WP11", *YARD), move(20, *YARD), move(30, 30000, 10000))
    assert (state.workpieces["WP11"].x, state.workpieces["WP11"].y) == YARD


def test_fail_freezes_the_held_workpiece_at_its_last_valid_coordinates() -> None:
    state, _ = run(
        *holding_wp11(),
        move(20, 30000, 10000),
        observe(30, "grasp", 30000, 10000),
        move(40, 50000, 5000),
    )
    assert state.workpieces["WP11"].status == "Carried"
    assert (state.workpieces["WP11"].x, state.workpieces["WP11"].y) == (30000, 10000)


def test_a_release_in_the_exit_region_sends_the_workpiece_out() -> None:
    state, events = run(*holding_wp11(), observe(60, "release", *EXIT))
    assert events[-2:] == ["Release", "Outgoing"]
    assert state.workpieces["WP11"].status == "Terminated"
    assert state.cranes["crane-1"].status == "Idle"


def test_a_workpiece_carried_beyond_the_floorplan_leaves_the_shop() -> None:
    state, events = run(*holding_wp11(), move(60, 67500, 2000))
    assert events[-1] == "Outgoing"
    assert state.workpieces["WP11"].status == "Terminated"
    assert state.cranes["crane-1"].status == "Idle"


def test_two_cranes_run_independent_machines() -> None:
    state, events = run(
        register(0, "WP11", *YARD),
        register(1, "WP12", *FORGING),
        observe(10, "grasp", *YARD, crane="crane-1"),
        observe(11, "grasp", *FORGING, crane="crane-2"),
        observe(20, "release", *FORGING, crane="crane-1"),
    )
    assert state.cranes["crane-1"].status == "Idle"
    assert state.cranes["crane-2"].workpiece == "WP12"
    assert events.count("Grasp") == 2


# --- Facts that do not fit the state ------------------------------------------------------


@pytest.mark.parametrize(
    ("setup", "fact", "reason"),
    [
        ([register(0, "WP11", *YARD)], register(5, "WP11", *FORGING), "already registered"),
        ([], WorkpieceDispatched(time=at(5), workpiece="WP99"), "not registered"),
        (
            [register(0, "WP11", *YARD), WorkpieceDispatched(time=at(1), workpiece="WP11")],
            WorkpieceDispatched(time=at(5), workpiece="WP11"),
            "already left",
        ),
        ([], CraneRecovered(time=at(5), crane="crane-1", to="idle"), "not in Error"),
        (
            [observe(1, "release", *YARD)],
            CraneRecovered(time=at(5), crane="crane-1", to="holding", workpiece="WP99"),
            "not registered",
        ),
        (
            [*holding_wp11(), observe(20, "release", *YARD, crane="crane-2")],
            CraneRecovered(time=at(30), crane="crane-2", to="holding", workpiece="WP11"),
            "carried by crane-1",
        ),
        (
            [*holding_wp11(), register(15, "WP12", *FORGING), observe(20, "grasp", *YARD)],
            CraneRecovered(time=at(30), crane="crane-1", to="holding", workpiece="WP12"),
            "still holds WP11",
        ),
        (
            [observe(1, "release", *YARD)],
            CraneFailed(time=at(5), crane="crane-1"),
            "already in Error",
        ),
    ],
    ids=[
        "second-registration",
        "dispatch-unknown",
        "dispatch-twice",
        "recover-without-error",
        "recover-holding-unknown",
        "recover-holding-carried-elsewhere",
        "recover-holding-another-while-holding",
        "fail-while-in-error",
    ],
)
def test_a_fact_that_does_not_fit_is_rejected_and_changes_nothing(
    setup: list[Fact], fact: Fact, reason: str
) -> None:
    state = fold(setup, SITE).state
    before = state.copy()
    message = check(state, fact)
    assert message is not None
    assert reason in message
    with pytest.raises(Rejected, match=reason):
        apply(state, fact, SITE)
    assert state == before


def test_the_fold_reports_rejections_and_goes_on() -> None:
    result = fold(
        [register(0, "WP11", *YARD), register(5, "WP11", *FORGING), observe(10, "grasp", *YARD)],
        SITE,
    )
    assert [r.reason for r in result.rejections] == ["workpiece WP11 is already registered"]
    assert result.state.cranes["crane-1"].workpiece == "WP11"


def test_derived_events_carry_time_place_and_recorded_instant() -> None:
    recorded = at(25)
    grasp = observe(10, "grasp", *YARD).model_copy(update={"recorded": recorded})
    result = fold([register(0, "WP11", *YARD), grasp], SITE)
    event = result.derived[-1]
    assert (event.type, event.time, event.crane, event.workpiece) == (
        "Grasp",
        at(10),
        "crane-1",
        "WP11",
    )
    assert (event.x, event.y, event.z, event.recorded) == (*YARD, 900.0, recorded)
