"""Appending facts and reading them back: positions, order, recorded times, stored form."""

from __future__ import annotations

import json

import pytest

from backend.domain.events import Fact, WorkpieceRegistered
from backend.domain.timestamps import NaiveTimeError, to_ms
from backend.store import AppendResult, EventStore, StoredFact
from tests.integration.store.builders import (
    START,
    at,
    dispatched,
    observed,
    registered,
    registered_workpieces,
    workpieces,
)
from tests.integration.store.conftest import SteppingClock
from tests.integration.store.raw import RawDatabase


def test_an_empty_log_has_head_zero_and_nothing_to_read(store: EventStore) -> None:
    assert store.head() == 0
    assert store.read() == []
    assert store.read_entries(after=0) == []
    assert store.read_between(None, None) == []
    assert list(store.iter_all()) == []


def test_facts_get_dense_positions_in_the_order_given(store: EventStore) -> None:
    first = store.append([registered("WP1", 0), observed(5), dispatched("WP1", 60)])
    second = store.append([registered("WP2", 70)])

    assert first == AppendResult(positions=(1, 2, 3), appended=3, duplicates=0, head=3)
    assert second == AppendResult(positions=(4,), appended=1, duplicates=0, head=4)
    assert [entry.position for entry in store.read_entries()] == [1, 2, 3, 4]
    assert store.head() == 4


def test_read_returns_the_facts_with_recorded_set_by_the_store_clock(
    store: EventStore, clock: SteppingClock
) -> None:
    facts: list[Fact] = [registered("WP1", 0), observed(5)]
    store.append(facts)
    first_commit = clock.now
    clock.advance(2.5)
    store.append([dispatched("WP1", 60)])

    read = store.read()

    assert read[:2] == [fact.model_copy(update={"recorded": first_commit}) for fact in facts]
    assert read[2] == dispatched("WP1", 60).model_copy(update={"recorded": clock.now})


def test_a_recorded_time_given_by_the_sender_is_replaced_by_the_commit_time(
    store: EventStore, clock: SteppingClock
) -> None:
    claimed = registered("WP1").model_copy(update={"recorded": at(-3600)})

    store.append([claimed])

    assert store.read()[0].recorded == clock.now


def test_reading_after_a_position_catches_up_from_there(store: EventStore) -> None:
    store.append(workpieces(10))

    assert [e.position for e in store.read_entries(after=7)] == [8, 9, 10]
    assert [e.position for e in store.read_entries(after=2, limit=3)] == [3, 4, 5]
    assert registered_workpieces(store.read(after=8)) == ["WP8", "WP9"]
    assert store.read_entries(after=10) == []


def test_json_objects_are_validated_into_facts(store: EventStore) -> None:
    obj = {
        "type": "WorkpieceRegistered",
        "time": "2024-10-01T06:00:00.000Z",
        "workpiece": "WP1",
        "x": 20000.0,
        "y": 8000.0,
    }

    result = store.append([obj])

    assert result.positions == (1,)
    assert store.read()[0].model_copy(update={"recorded": None}) == registered("WP1")


def test_the_stored_row_is_the_canonical_json_without_recorded(
    store: EventStore, raw: RawDatabase, clock: SteppingClock
) -> None:
    fact = WorkpieceRegistered(id="reg-1", time=at(1.5), workpiece="WP1", x=1.0, y=2.0, by="mes")

    store.append([fact])

    [(position, event_id, kind, time_ms, recorded_ms, data)] = raw.events()
    assert (position, event_id, kind) == (1, "reg-1", "WorkpieceRegistered")
    assert time_ms == to_ms(at(1.5))
    assert recorded_ms == to_ms(clock.now)
    assert data == (
        '{"by":"mes","id":"reg-1","time":"2024-10-01T06:00:01.500Z","type":"WorkpieceRegistered",'
        '"workpiece":"WP1","x":1.0,"y":2.0}'
    )
    assert json.loads(data) == fact.to_json()


def test_iter_all_streams_the_whole_log_in_chunks(store: EventStore) -> None:
    store.append(workpieces(25))

    entries = list(store.iter_all(chunk=7))

    assert [e.position for e in entries] == list(range(1, 26))
    assert all(isinstance(e, StoredFact) for e in entries)


class TestReadingByFactTime:
    def test_orders_by_fact_time_then_position_not_by_arrival(self, store: EventStore) -> None:
        # Perception reports late: position order is not time order.
        store.append([observed(30), registered("WP1", 10), observed(20), registered("WP2", 20)])

        entries = store.read_entries_between(None, None)

        assert [(e.fact.time, e.position) for e in entries] == [
            (at(10), 2),
            (at(20), 3),
            (at(20), 4),
            (at(30), 1),
        ]

    def test_both_bounds_are_inclusive(self, store: EventStore) -> None:
        store.append(workpieces(6))  # at 0, 1, ... 5 s

        facts = store.read_between(at(1), at(3))

        assert [f.time for f in facts] == [at(1), at(2), at(3)]

    def test_either_bound_may_be_open(self, store: EventStore) -> None:
        store.append(workpieces(4))

        assert [f.time for f in store.read_between(None, at(1))] == [at(0), at(1)]
        assert [f.time for f in store.read_between(at(2), None)] == [at(2), at(3)]

    def test_a_bound_between_milliseconds_rounds_inwards(self, store: EventStore) -> None:
        store.append(workpieces(3))
        half_ms = at(0.0005)

        assert [f.time for f in store.read_between(half_ms, at(1.0005))] == [at(1)]

    def test_chunks_never_split_or_repeat_facts_sharing_a_millisecond(
        self, store: EventStore
    ) -> None:
        same_time = [registered(f"WP{i}", 5) for i in range(9)]
        store.append([registered("early", 1), *same_time, registered("late", 9)])

        entries = list(store.iter_between(None, None, chunk=4))

        assert [e.position for e in entries] == list(range(1, 12))

    def test_naive_bounds_are_refused(self, store: EventStore) -> None:
        with pytest.raises(NaiveTimeError):
            store.read_between(START.replace(tzinfo=None), None)
