"""The log is append-only in the database itself, whatever SQL reaches it (principle 1)."""

from __future__ import annotations

import pytest
import sqlalchemy as sa

from backend.store import AppendOnlyViolation, EventStore
from backend.store.factory import create_engine_for
from backend.store.sql import translate_errors
from tests.integration.store.builders import position, workpieces
from tests.integration.store.raw import RawDatabase

APPEND_ONLY = "the event log is append-only"


@pytest.fixture
def logged(store: EventStore) -> EventStore:
    store.append(workpieces(3))
    return store


@pytest.mark.parametrize(
    "statement",
    [
        "UPDATE events SET data = '{}' WHERE position = 2",
        "UPDATE events SET recorded_ms = recorded_ms + 1",
        "DELETE FROM events WHERE position = 3",
        "DELETE FROM events WHERE position > 0",
    ],
)
def test_updates_and_deletes_are_refused_and_the_log_is_unchanged(
    logged: EventStore, raw: RawDatabase, statement: str
) -> None:
    before = raw.events()

    with pytest.raises(raw.driver_error, match=APPEND_ONLY):
        raw.execute(statement)

    assert raw.events() == before
    assert logged.head() == 3


def test_emptying_the_table_at_once_is_refused(
    logged: EventStore, raw: RawDatabase, engine_name: str
) -> None:
    # PostgreSQL's TRUNCATE fires no DELETE trigger; SQLite has no TRUNCATE, and its
    # whole-table DELETE shortcut (the truncate optimisation) is off on a table with triggers.
    empty_all = {"postgres": "TRUNCATE events", "sqlite": "DELETE FROM events"}[engine_name]
    before = raw.events()

    with pytest.raises(raw.driver_error, match=APPEND_ONLY):
        raw.execute(empty_all)

    assert raw.events() == before


def test_an_insert_cannot_overwrite_an_event(
    logged: EventStore, raw: RawDatabase, engine_name: str
) -> None:
    before = raw.events()
    columns = "(position, event_id, type, time_ms, recorded_ms, data)"
    values = "(2, 'forged', 'WorkpieceRegistered', 0, 0, '{}')"
    overwrite = {
        # REPLACE deletes the old row without firing DELETE triggers.
        "sqlite": f"INSERT OR REPLACE INTO events {columns} VALUES {values}",
        "postgres": f"INSERT INTO events {columns} VALUES {values} "
        "ON CONFLICT (position) DO UPDATE SET data = excluded.data",
    }[engine_name]

    with pytest.raises(raw.driver_error, match=APPEND_ONLY):
        raw.execute(overwrite)

    assert raw.events() == before


def test_the_refusal_reaches_store_code_as_append_only_violation(
    logged: EventStore, store_url: str
) -> None:
    engine = create_engine_for(store_url)
    try:
        with (
            pytest.raises(AppendOnlyViolation, match=APPEND_ONLY),
            translate_errors(logged.url, "rewriting history"),
            engine.begin() as connection,
        ):
            connection.execute(sa.text("DELETE FROM events"))
    finally:
        engine.dispose()


def test_telemetry_is_not_append_only_it_is_pruned(store: EventStore) -> None:
    store.append_positions([position(s) for s in range(10)])

    removed = store.prune_positions(before=position(4).time)

    assert removed == 4
    assert [p.time for p in store.read_positions("crane-1")] == [
        position(s).time for s in range(4, 10)
    ]
