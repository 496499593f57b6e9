"""Crane telemetry beside the log: stored per crane and millisecond, read by time window."""

from __future__ import annotations

from backend.domain.events import CranePosition
from backend.store import EventStore
from tests.integration.store.builders import at, position


def test_positions_are_read_back_per_crane_in_time_order_within_inclusive_bounds(
    store: EventStore,
) -> None:
    store.append_positions([position(s, "crane-1", x=1000.0 * s) for s in (3, 1, 2, 0, 4)])
    store.append_positions([position(s, "crane-2") for s in range(5)])

    window = store.read_positions("crane-1", at(1), at(3))

    assert window == [position(s, "crane-1", x=1000.0 * s) for s in (1, 2, 3)]
    assert len(store.read_positions("crane-2")) == 5
    assert store.read_positions("crane-3") == []


def test_every_field_survives_the_round_trip(store: EventStore) -> None:
    full = CranePosition(
        time=at(1.234),
        crane="crane-1",
        x=12_345.5,
        y=6_789.25,
        z=7_000.0,
        region="furnace-2",
        cameras=("c1", "c3"),
        residual_mm=42.5,
        quality="multi_view",
    )

    store.append_positions([full])

    assert store.read_positions("crane-1") == [full]


def test_a_resent_position_is_stored_once(store: EventStore) -> None:
    assert store.append_positions([position(s) for s in range(3)]) == 3

    assert store.append_positions([position(s) for s in range(5)]) == 2
    assert store.append_positions([]) == 0
    assert len(store.read_positions("crane-1")) == 5


def test_telemetry_is_not_in_the_log(store: EventStore) -> None:
    store.append_positions([position(0)])

    assert store.head() == 0


def test_the_latest_position_at_an_instant_is_one_lookup_bounded_by_staleness(
    store: EventStore,
) -> None:
    store.append_positions([position(s, "crane-1", x=1000.0 * s) for s in (0, 10, 20)])

    assert store.latest_position("crane-1") == position(20, "crane-1", x=20_000.0)
    assert store.latest_position("crane-1", at(15)) == position(10, "crane-1", x=10_000.0)
    assert store.latest_position("crane-1", at(10)) == position(10, "crane-1", x=10_000.0)
    assert store.latest_position("crane-1", at(15), since=at(12)) is None
    assert store.latest_position("crane-1", at(-1)) is None
    assert store.latest_position("crane-2") is None
