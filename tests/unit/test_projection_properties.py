"""Invariants of the FSM projection over arbitrary fact sequences (hypothesis).

The sequences are drawn from a small world, two cranes, five workpieces and a handful of
places, so that grasps often find a workpiece, releases land in the exit, recoveries name real
workpieces, and every branch of the FSM is exercised, valid and invalid alike.
"""

from __future__ import annotations

import contextlib
from datetime import UTC, datetime, timedelta

from hypothesis import given, settings
from hypothesis import strategies as st

from backend.domain.events import (
    ActivityObserved,
    CraneFailed,
    CranePosition,
    CraneRecovered,
    Fact,
    WorkpieceDispatched,
    WorkpieceRegistered,
)
from backend.domain.fsm import Rejected, ShopState, WorkpieceState, apply
from backend.domain.projection import OutOfOrder, Projection, fold, state_hash
from backend.sites import default_site

SITE = default_site()
START = datetime(2024, 10, 1, tzinfo=UTC)
CRANES = ("crane-1", "crane-2")
PIECES = ("WP1", "WP2", "WP3", "WP4", "WP5")
PLACES = (
    (20000.0, 8000.0),
    (20300.0, 8200.0),
    (5000.0, 19000.0),
    (62000.0, 17000.0),
    (62000.0, 2000.0),  # the exit
    (67500.0, 2000.0),  # beyond the floorplan
)

places = st.sampled_from(PLACES)
cranes = st.sampled_from(CRANES)
pieces = st.sampled_from(PIECES)


@st.composite
def fact_at(draw: st.DrawFn, time: datetime) -> Fact:
    kind = draw(st.integers(0, 9))
    x, y = draw(places)
    if kind <= 1:
        return WorkpieceRegistered(time=time, workpiece=draw(pieces), x=x, y=y)
    if kind <= 5:
        activity = draw(st.sampled_from(["grasp", "release", "none"]))
        return ActivityObserved(time=time, crane=draw(cranes), activity=activity, x=x, y=y, z=900.0)
    if kind == 6:
        return CranePosition(time=time, crane=draw(cranes), x=x, y=y, z=3000.0)
    if kind == 7:
        return WorkpieceDispatched(time=time, workpiece=draw(pieces))
    if kind == 8:
        return CraneFailed(time=time, crane=draw(cranes))
    if draw(st.booleans()):
        return CraneRecovered(time=time, crane=draw(cranes), to="holding", workpiece=draw(pieces))
    put_down = draw(st.booleans())
    return CraneRecovered(
        time=time,
        crane=draw(cranes),
        to="idle",
        x=x if put_down else None,
        y=y if put_down else None,
    )


@st.composite
def histories(draw: st.DrawFn, max_size: int = 40) -> list[Fact]:
    """Facts in canonical order; some share an instant, as two cranes' reports can."""
    count = draw(st.integers(0, max_size))
    seconds = sorted(draw(st.lists(st.integers(0, 600), min_size=count, max_size=count)))
    return [draw(fact_at(START + timedelta(seconds=s))) for s in seconds]


def check_invariants(state: ShopState) -> None:
    for crane_id, crane in state.cranes.items():
        if crane.status == "Holding":
            assert crane.workpiece is not None, f"{crane_id} holds nothing"
            piece = state.workpieces[crane.workpiece]
            assert piece.status == "Carried"
            assert piece.crane == crane_id
    for piece_id, piece in state.workpieces.items():
        holders = [c for c, crane in state.cranes.items() if crane.workpiece == piece_id]
        assert len(holders) <= 1, f"{piece_id} coupled to {holders}"
        if piece.status == "Carried":
            assert holders == [piece.crane]
        else:
            assert piece.crane is None
            assert holders == []
        assert (piece_id in state.placed) == (piece.status == "Placed")


@settings(max_examples=300, deadline=None)
@given(histories())
def test_couplings_stay_consistent_at_every_step(facts: list[Fact]) -> None:
    state = ShopState.initial(SITE)
    for fact in facts:
        with contextlib.suppress(Rejected):
            apply(state, fact, SITE)
        check_invariants(state)


@settings(max_examples=200, deadline=None)
@given(histories())
def test_terminated_workpieces_never_change(facts: list[Fact]) -> None:
    state = ShopState.initial(SITE)
    terminated: dict[str, WorkpieceState] = {}
    for fact in facts:
        with contextlib.suppress(Rejected):
            apply(state, fact, SITE)
        for piece_id, frozen in terminated.items():
            assert state.workpieces[piece_id] == frozen
        for piece_id, piece in state.workpieces.items():
            if piece.status == "Terminated":
                terminated.setdefault(piece_id, piece)


@settings(max_examples=200, deadline=None)
@given(histories())
def test_replay_is_deterministic(facts: list[Fact]) -> None:
    first, second = fold(facts, SITE), fold(list(facts), SITE)
    assert first.derived == second.derived
    assert state_hash(first.state, SITE) == state_hash(second.state, SITE)


@settings(max_examples=200, deadline=None)
@given(histories(), st.data())
def test_a_snapshot_folded_with_the_tail_equals_the_full_fold(
    facts: list[Fact], data: st.DataObject
) -> None:
    cut = data.draw(st.integers(0, len(facts)))
    head = fold(facts[:cut], SITE)
    tail = fold(facts[cut:], SITE, initial=head.state)
    full = fold(facts, SITE)
    assert tail.state == full.state
    assert head.derived + tail.derived == full.derived


@settings(max_examples=200, deadline=None)
@given(histories(), st.integers(1, 5), st.integers(-10, 620))
def test_the_state_at_t_is_the_fold_of_the_facts_up_to_t(
    facts: list[Fact], every: int, offset_s: int
) -> None:
    projection = Projection(SITE, snapshot_every=every)
    for seq, fact in enumerate(facts):
        projection.apply(fact, seq)
    t = START + timedelta(seconds=offset_s)
    _, key = projection.snapshot_at(t)
    tail = [f for seq, f in enumerate(facts) if key is None or (f.time, seq) > key]
    expected = fold([f for f in facts if f.time <= t], SITE).state
    assert projection.state_at(t, tail) == expected


@settings(max_examples=200, deadline=None)
@given(histories(), st.randoms(use_true_random=False), st.integers(1, 4))
def test_late_facts_rewind_to_the_same_state_as_an_ordered_fold(
    facts: list[Fact], random: object, every: int
) -> None:
    """Perception reports arrive out of time order; rewinding must hide that completely."""
    arrival = list(facts)
    random.shuffle(arrival)  # type: ignore[attr-defined]
    log: list[tuple[int, Fact]] = []
    projection = Projection(SITE, snapshot_every=every)
    for seq, fact in enumerate(arrival):
        log.append((seq, fact))
        try:
            projection.apply(fact, seq)
        except OutOfOrder as late:
            since = projection.rewind(late.key)
            replay = sorted(
                ((f.time, s), f) for s, f in log if since is None or (f.time, s) > since
            )
            for (_, s), f in replay:
                projection.apply(f, s)
    ordered = [f for _, f in sorted(((f.time, s), f) for s, f in log)] if log else []
    assert projection.state == fold(ordered, SITE).state
