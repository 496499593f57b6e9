"""Appends are idempotent by event id (DESIGN.md principle 7: workers resend their spool)."""

from __future__ import annotations

import pytest

from backend.domain.events import WorkpieceRegistered
from backend.store import AppendResult, ConcurrencyConflict, EventIdReused, EventStore
from tests.integration.store.builders import at, observed, registered, workpieces
from tests.integration.store.raw import RawDatabase


def test_the_same_fact_appended_a_thousand_times_is_stored_once(
    store: EventStore, raw: RawDatabase
) -> None:
    fact = observed(5)

    results = [store.append([fact]) for _ in range(1_000)]

    assert results[0] == AppendResult(positions=(1,), appended=1, duplicates=0, head=1)
    assert set(results[1:]) == {AppendResult(positions=(1,), appended=0, duplicates=1, head=1)}
    assert len(raw.events()) == 1
    assert store.head() == 1


def test_facts_without_an_id_are_the_same_event_when_their_content_is(
    store: EventStore,
) -> None:
    store.append([observed(5)])

    again = store.append([observed(5)])
    other = store.append([observed(6)])

    assert (again.positions, again.duplicates) == ((1,), 1)
    assert (other.positions, other.appended) == ((2,), 1)


def test_repeats_within_one_batch_collapse_to_one_fact(store: EventStore) -> None:
    a, b = registered("WP1"), registered("WP2")

    result = store.append([a, b, a, a, b])

    assert result == AppendResult(positions=(1, 2, 1, 1, 2), appended=2, duplicates=3, head=2)
    assert len(store.read()) == 2


def test_a_batch_mixing_stored_and_new_facts_appends_only_the_new(store: EventStore) -> None:
    store.append(workpieces(3))
    old = workpieces(3)

    result = store.append([registered("new-1", 10), old[1], registered("new-2", 11), old[0]])

    assert result == AppendResult(positions=(4, 2, 5, 1), appended=2, duplicates=2, head=5)


def test_an_id_reused_for_a_different_fact_is_refused_and_nothing_is_stored(
    store: EventStore,
) -> None:
    store.append([WorkpieceRegistered(id="reg-1", time=at(0), workpiece="WP1", x=1.0, y=2.0)])
    impostor = WorkpieceRegistered(id="reg-1", time=at(0), workpiece="WP2", x=1.0, y=2.0)

    with pytest.raises(EventIdReused) as raised:
        store.append([registered("WP3"), impostor])

    assert raised.value.event_id == "reg-1"
    assert store.head() == 1


def test_an_id_repeated_with_different_content_in_one_batch_is_refused(store: EventStore) -> None:
    first = WorkpieceRegistered(id="reg-1", time=at(0), workpiece="WP1", x=1.0, y=2.0)
    second = WorkpieceRegistered(id="reg-1", time=at(0), workpiece="WP1", x=1.0, y=3.0)

    with pytest.raises(EventIdReused):
        store.append([first, second])

    assert store.head() == 0


class TestRetriesWithAnExpectedPosition:
    def test_a_retry_of_an_append_that_succeeded_succeeds_again(self, store: EventStore) -> None:
        batch = workpieces(3)
        store.append(batch, expected_position=0)
        store.append([registered("someone-else", 9)])

        # The first reply was lost; the sender retries with the head it saw then.
        retry = store.append(batch, expected_position=0)

        assert retry == AppendResult(positions=(1, 2, 3), appended=0, duplicates=3, head=4)

    def test_a_stale_batch_with_anything_new_in_it_conflicts(self, store: EventStore) -> None:
        batch = workpieces(2)
        store.append(batch, expected_position=0)

        with pytest.raises(ConcurrencyConflict) as raised:
            store.append([*batch, registered("new", 9)], expected_position=0)

        assert (raised.value.expected, raised.value.actual) == (0, 2)
        assert store.head() == 2
