"""Bad input stores nothing: validation happens before the transaction, failures roll back."""

from __future__ import annotations

from typing import Any

import pytest

from backend.domain.events import BadEvent, DerivedEvent
from backend.store import EventStore, StoreError
from tests.integration.store.builders import START, observed, registered, workpieces
from tests.integration.store.raw import RawDatabase


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        (
            {"type": "ActivityObserved", "time": "2024-10-01T06:00:00.000Z", "crane": "crane-1"},
            "activity",
        ),
        ({"type": "Grasp", "time": "2024-10-01T06:00:00.000Z"}, "derived event"),
        ({"type": "Teleported"}, "unknown event type"),
        (
            {
                "type": "WorkpieceRegistered",
                "time": "2024-10-01T06:00:00",
                "workpiece": "WP1",
                "x": 0,
                "y": 0,
            },
            "time",
        ),
        ("WorkpieceRegistered WP1", "expected a recorded fact or a JSON object"),
        (DerivedEvent(type="Grasp", time=START, crane="crane-1"), "DerivedEvent"),
    ],
)
def test_an_invalid_fact_raises_bad_event_and_its_batch_stores_nothing(
    store: EventStore, bad: Any, message: str
) -> None:
    store.append(workpieces(2))

    with pytest.raises(BadEvent, match=message):
        store.append([registered("WP8", 8), bad, registered("WP9", 9)])

    assert store.head() == 2


def test_a_batch_the_database_refuses_halfway_stores_nothing(
    store: EventStore, raw: RawDatabase
) -> None:
    store.append(workpieces(2))
    raw.refuse_inserts_containing("poison")

    with pytest.raises(StoreError, match="test trigger refused the fact"):
        store.append([registered("WP8", 8), registered("poison-1", 9), observed(10)])

    assert store.head() == 2
    assert store.append([registered("WP8", 8)]).positions == (3,)


def test_a_negative_expected_position_is_a_caller_error(store: EventStore) -> None:
    with pytest.raises(ValueError, match="expected_position"):
        store.append([registered("WP1")], expected_position=-1)


def test_telemetry_takes_only_crane_positions(store: EventStore) -> None:
    with pytest.raises(BadEvent, match="CranePosition"):
        store.append_positions([observed(1)])  # type: ignore[list-item]
