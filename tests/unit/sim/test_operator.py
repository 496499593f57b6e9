"""The twin's operator corrects each Fail from the truth, as the paper's validation did by hand.

The truth is written as the twin writes it (``cranes.jsonl`` / ``workpieces.jsonl`` records);
the facts go through the real FSM. Times are seconds after a fixed start.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Any

import pytest

from backend.domain.events import (
    Activity,
    ActivityObserved,
    CraneRecovered,
    Fact,
    WorkpieceRegistered,
)
from backend.domain.suggestions import Recovery
from backend.domain.timestamps import format_time
from backend.sites import default_site
from sim.operator import OperatedLoads, TrueShop, agrees, corrected_fold

SITE = default_site()
START = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)
YARD = (20000.0, 8000.0)
ELSEWHERE = (40000.0, 15000.0)


def at(seconds: float) -> datetime:
    return START + timedelta(seconds=seconds)


def observe(seconds: float, activity: Activity, x: float, y: float) -> ActivityObserved:
    return ActivityObserved(time=at(seconds), crane="crane-1", activity=activity, x=x, y=y, z=300)


def crane_record(seconds: float, holding: str | None) -> dict[str, Any]:
    return {"time": format_time(at(seconds)), "crane": "crane-1", "holding": holding}


def piece_record(seconds: float, state: str, x: float, y: float) -> dict[str, Any]:
    return {"time": format_time(at(seconds)), "workpiece": "WP1", "state": state, "x": x, "y": y}


REGISTERED: list[Fact] = [WorkpieceRegistered(time=at(0), workpiece="WP1", x=YARD[0], y=YARD[1])]


def types(events: list[Any]) -> list[str]:
    return [e.type for e in events]


def test_a_grasp_seen_as_release_is_corrected_to_holding_the_workpiece_really_held() -> None:
    truth = TrueShop(
        [crane_record(0, None), crane_record(10, "WP1")],
        [piece_record(0, "placed", *YARD), piece_record(10, "carried", *YARD)],
    )
    facts = [*REGISTERED, observe(10, "release", *YARD)]

    folded = corrected_fold(facts, SITE, truth, delay_s=15)

    assert types(folded.result.derived) == ["Incoming", "Fail", "RecoverHolding"]
    recovery = folded.result.derived[-1]
    assert recovery.time == at(25)
    assert recovery.workpiece == "WP1"
    assert folded.result.state.crane("crane-1").status == "Holding"
    assert [c.to for c in folded.corrections] == ["holding"]


def test_a_missed_release_is_corrected_to_idle_with_the_workpiece_where_it_really_rests() -> None:
    truth = TrueShop(
        [crane_record(0, None), crane_record(10, "WP1"), crane_record(50, None)],
        [
            piece_record(0, "placed", *YARD),
            piece_record(10, "carried", *YARD),
            piece_record(50, "placed", *ELSEWHERE),
        ],
    )
    # The release at 50 s was missed; the crane's next grasp (of nothing) fails.
    facts = [*REGISTERED, observe(10, "grasp", *YARD), observe(80, "grasp", 30000.0, 3000.0)]

    folded = corrected_fold(facts, SITE, truth, delay_s=5)

    assert types(folded.result.derived) == ["Incoming", "Grasp", "Fail", "RecoverIdle"]
    piece = folded.result.state.active["WP1"]
    assert (piece.status, piece.x, piece.y) == ("Placed", *ELSEWHERE)
    assert folded.result.state.crane("crane-1").status == "Idle"


def test_one_correction_per_error_episode_however_many_fails_it_raises() -> None:
    truth = TrueShop([crane_record(0, None)], [piece_record(0, "placed", *YARD)])
    facts = [
        *REGISTERED,
        observe(10, "release", *YARD),
        observe(12, "release", *YARD),
        observe(14, "grasp", *ELSEWHERE),
    ]

    folded = corrected_fold(facts, SITE, truth, delay_s=15)

    assert types(folded.result.derived) == ["Incoming", "Fail", "Fail", "Fail", "RecoverIdle"]
    assert len(folded.corrections) == 1


def test_a_later_primitive_is_folded_onto_the_corrected_state() -> None:
    truth = TrueShop(
        [crane_record(0, None), crane_record(10, "WP1")],
        [piece_record(0, "placed", *YARD), piece_record(10, "carried", *YARD)],
    )
    facts = [*REGISTERED, observe(10, "release", *YARD), observe(60, "release", *ELSEWHERE)]

    folded = corrected_fold(facts, SITE, truth, delay_s=15)

    assert types(folded.result.derived) == ["Incoming", "Fail", "RecoverHolding", "Release"]
    assert folded.result.state.active["WP1"].x == ELSEWHERE[0]


def test_until_folds_the_shop_as_it_stood_then_before_the_operator_had_acted() -> None:
    truth = TrueShop(
        [crane_record(0, None), crane_record(10, "WP1")],
        [piece_record(0, "placed", *YARD), piece_record(10, "carried", *YARD)],
    )
    facts = [*REGISTERED, observe(10, "release", *YARD)]

    before = corrected_fold(facts, SITE, truth, delay_s=15, until=at(24))
    after = corrected_fold(facts, SITE, truth, delay_s=15, until=at(25))

    assert types(before.result.derived) == ["Incoming", "Fail"]
    assert before.result.state.crane("crane-1").status == "Error"
    assert types(after.result.derived) == ["Incoming", "Fail", "RecoverHolding"]


def test_the_pipelines_load_is_the_store_the_operator_corrects() -> None:
    # the pipeline saw a release where the crane grasped WP1: the store fails it, the operator
    # corrects it 15 s later, and from then the pipeline is told the crane holds WP1
    truth = TrueShop(
        [crane_record(0, None), crane_record(10, "WP1")],
        [piece_record(0, "placed", *YARD), piece_record(10, "carried", *YARD)],
    )
    emitted: list[Fact] = []
    loads = OperatedLoads(SITE, truth, REGISTERED, lambda: emitted, delay_s=15)
    assert loads.holding("crane-1", at(5)) is False
    emitted.append(observe(10, "release", *YARD).model_copy(update={"recorded": at(12)}))
    assert loads.holding("crane-1", at(20)) is None  # in Error: the store cannot tell
    assert loads.holding("crane-1", at(26)) is None  # the operator saw it at 12 s
    assert loads.holding("crane-1", at(27)) is True


def test_an_operator_who_sees_a_fail_when_it_is_recorded_acts_after_that() -> None:
    truth = TrueShop(
        [crane_record(0, None), crane_record(10, "WP1")],
        [piece_record(0, "placed", *YARD), piece_record(10, "carried", *YARD)],
    )
    late = observe(10, "release", *YARD).model_copy(update={"recorded": at(30)})
    folded = corrected_fold([*REGISTERED, late], SITE, truth, delay_s=15, seen_when_recorded=True)
    assert folded.result.derived[-1].type == "RecoverHolding"
    assert folded.result.derived[-1].time == at(45)
    # by default the operator acts after the Fail's instant, as the scored fold does
    folded = corrected_fold([*REGISTERED, late], SITE, truth, delay_s=15)
    assert folded.result.derived[-1].time == at(25)


def test_without_a_fail_the_fold_is_the_plain_one() -> None:
    truth = TrueShop([crane_record(0, None)], [piece_record(0, "placed", *YARD)])
    facts = [*REGISTERED, observe(10, "grasp", *YARD), observe(40, "release", *ELSEWHERE)]

    folded = corrected_fold(facts, SITE, truth)

    assert types(folded.result.derived) == ["Incoming", "Grasp", "Release"]
    assert folded.corrections == []


def test_truth_records_out_of_order_are_refused_naming_the_entity() -> None:
    with pytest.raises(ValueError, match="crane crane-1"):
        TrueShop([crane_record(10, None), crane_record(5, None)], [])


def test_a_negative_delay_is_refused() -> None:
    truth = TrueShop([], [])
    with pytest.raises(ValueError, match="delay"):
        corrected_fold(REGISTERED, SITE, truth, delay_s=-1)


def release_of_a_grasped_piece(confidence: float) -> list[Fact]:
    """The crane really grasps WP1 at 10 s; perception calls it a release."""
    seen = observe(10, "release", *YARD).model_copy(update={"confidence": confidence})
    return [*REGISTERED, seen]


GRASPED = TrueShop(
    [crane_record(0, None), crane_record(10, "WP1")],
    [piece_record(0, "placed", *YARD), piece_record(10, "carried", *YARD)],
)


def test_a_sure_release_while_idle_is_first_explained_as_a_missed_grasp_and_that_is_wrong() -> None:
    (check,) = corrected_fold(release_of_a_grasped_piece(0.95), SITE, GRASPED).suggestions

    assert (check.correction.to, check.correction.workpiece) == ("holding", "WP1")
    assert check.ranked[0].to == "idle"
    assert check.rank == 2  # RecoverHolding WP1 comes second


def test_a_grasp_placed_beyond_the_radius_is_first_explained_by_the_nearest_workpiece() -> None:
    # localization put the grasp 1 m from WP1, beyond delta (0.8 m): the FSM fails it
    seen = ActivityObserved(
        time=at(10), crane="crane-1", activity="grasp", x=YARD[0] + 1_000, y=YARD[1], z=300,
        confidence=0.9,
    )  # fmt: skip

    (check,) = corrected_fold([*REGISTERED, seen], SITE, GRASPED).suggestions

    assert (check.ranked[0].to, check.ranked[0].workpiece) == ("holding", "WP1")
    assert check.rank == 1


@pytest.mark.parametrize(
    ("recovery", "right"),
    [
        (Recovery("holding", "WP1"), True),
        (Recovery("holding", "WP2"), False),
        (Recovery("idle", x=40_500.0, y=15_000.0), True),  # within delta of where it rests
        (Recovery("idle", x=42_000.0, y=15_000.0), False),  # 2 m off on the yard floor
        (Recovery("idle"), False),  # left where it was last carried: not where it rests
    ],
)
def test_a_suggestion_is_right_when_it_records_the_same_correction(
    recovery: Recovery, right: bool
) -> None:
    holding = CraneRecovered(time=at(0), crane="crane-1", to="holding", workpiece="WP1", reason="r")
    put_down = CraneRecovered(
        time=at(0), crane="crane-1", to="idle", x=ELSEWHERE[0], y=ELSEWHERE[1], reason="r"
    )

    correction = holding if recovery.to == "holding" else put_down

    assert agrees(recovery, correction, SITE) is right


@pytest.mark.parametrize(
    ("x", "y", "right"), [(6_000.0, 17_500.0, True), (17_000.0, 17_500.0, False)]
)
def test_a_put_down_in_the_right_furnace_is_right_wherever_in_it(
    x: float, y: float, right: bool
) -> None:
    # the piece lies deep in furnace-1; the crane let go of it at the door
    inside = CraneRecovered(
        time=at(0), crane="crane-1", to="idle", x=6_000.0, y=21_000.0, reason="r"
    )

    assert agrees(Recovery("idle", x=x, y=y), inside, SITE) is right
