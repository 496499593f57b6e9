"""Direct access to a store's database, around the store: what a careless script could do.

The tests use it to try what the store must survive (UPDATE, DELETE, TRUNCATE, a transaction
left open while holding the append lock) and to look at the rows as stored. Connections are
the drivers' own (sqlite3, psycopg), in autocommit mode unless a test begins a transaction.
"""

from __future__ import annotations

import sqlite3
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import psycopg
import sqlalchemy as sa
from sqlalchemy.engine import make_url

from backend.domain.events import Fact
from backend.store.codec import encode_fact

Row = tuple[Any, ...]


class RawDatabase(ABC):
    driver_error: type[Exception]
    param: str

    def __init__(self, url: str) -> None:
        self.url = url
        self._opened: list[Any] = []

    @abstractmethod
    def _open(self) -> Any: ...

    def connect(self) -> Any:
        connection = self._open()
        self._opened.append(connection)
        return connection

    def close(self) -> None:
        for connection in self._opened:
            connection.close()

    def execute(self, sql: str, params: tuple[Any, ...] = ()) -> None:
        """Run one statement on a connection of its own (autocommit)."""
        connection = self.connect()
        if params:
            connection.execute(sql, params)
        else:  # no parameters: a literal '%' must not read as a placeholder
            connection.execute(sql)

    def events(self) -> list[Row]:
        """Every row of the log as stored, in position order."""
        connection = self.connect()
        cursor = connection.execute(
            "SELECT position, event_id, type, time_ms, recorded_ms, data FROM events "
            "ORDER BY position"
        )
        return [tuple(row) for row in cursor.fetchall()]

    @abstractmethod
    def begin_holding_append_lock(self, connection: Any) -> None:
        """Begin a transaction on ``connection`` that holds the lock appends take."""

    def insert_event(self, connection: Any, position: int, fact: Fact, recorded_ms: int) -> None:
        item = encode_fact(fact)
        marks = ", ".join([self.param] * 6)
        connection.execute(
            "INSERT INTO events (position, event_id, type, time_ms, recorded_ms, data) "
            f"VALUES ({marks})",
            (position, item.event_id, item.type, item.time_ms, recorded_ms, item.data),
        )

    @abstractmethod
    @contextmanager
    def watching_for_lock_waits(self) -> Iterator[threading.Event]:
        """An event set once some writer waits for the append lock."""

    @abstractmethod
    def refuse_inserts_containing(self, word: str) -> None:
        """Add a trigger that makes the database refuse any event whose data holds ``word``."""


class SqliteRaw(RawDatabase):
    driver_error = sqlite3.DatabaseError
    param = "?"

    def _open(self) -> sqlite3.Connection:
        database = make_url(self.url).database
        assert database is not None
        return sqlite3.connect(database, isolation_level=None, timeout=30, check_same_thread=False)

    def begin_holding_append_lock(self, connection: Any) -> None:
        connection.execute("BEGIN IMMEDIATE")

    @contextmanager
    def watching_for_lock_waits(self) -> Iterator[threading.Event]:
        # SQLite cannot report a connection waiting in its busy handler. What can be seen is
        # that a writer has sent BEGIN IMMEDIATE and not yet returned from it.
        waiting = threading.Event()

        def before(conn: Any, cursor: Any, statement: str, *args: Any) -> None:
            if statement.startswith("BEGIN IMMEDIATE"):
                waiting.set()

        sa.event.listen(sa.Engine, "before_cursor_execute", before)
        try:
            yield waiting
        finally:
            sa.event.remove(sa.Engine, "before_cursor_execute", before)

    def refuse_inserts_containing(self, word: str) -> None:
        self.execute(
            "CREATE TRIGGER test_refuse_word BEFORE INSERT ON events "
            f"WHEN NEW.data LIKE '%{word}%' "
            "BEGIN SELECT RAISE(ABORT, 'test trigger refused the fact'); END"
        )


class PostgresRaw(RawDatabase):
    driver_error = psycopg.Error
    param = "%s"

    def _open(self) -> psycopg.Connection[Any]:
        conninfo = make_url(self.url).set(drivername="postgresql")
        return psycopg.connect(conninfo.render_as_string(hide_password=False), autocommit=True)

    def begin_holding_append_lock(self, connection: Any) -> None:
        connection.execute("BEGIN")
        connection.execute("LOCK TABLE events IN EXCLUSIVE MODE")

    @contextmanager
    def watching_for_lock_waits(self) -> Iterator[threading.Event]:
        # The server knows: a lock on the events table requested and not granted.
        waiting = threading.Event()
        stop = threading.Event()
        observer = self.connect()

        def watch() -> None:
            while not stop.is_set() and not waiting.is_set():
                count = observer.execute(
                    "SELECT count(*) FROM pg_locks "
                    "WHERE NOT granted AND relation = 'events'::regclass"
                ).fetchone()[0]
                if count:
                    waiting.set()
                else:
                    time.sleep(0.01)  # polling the server, not synchronising the test

        thread = threading.Thread(target=watch, daemon=True)
        thread.start()
        try:
            yield waiting
        finally:
            stop.set()
            thread.join()

    def refuse_inserts_containing(self, word: str) -> None:
        self.execute(
            "CREATE FUNCTION test_refuse_word() RETURNS trigger LANGUAGE plpgsql AS $$ "
            f"BEGIN IF NEW.data LIKE '%{word}%' THEN "
            "RAISE EXCEPTION 'test trigger refused the fact'; END IF; RETURN NEW; END $$"
        )
        self.execute(
            "CREATE TRIGGER test_refuse_word BEFORE INSERT ON events "
            "FOR EACH ROW EXECUTE FUNCTION test_refuse_word()"
        )


def raw_database(url: str) -> RawDatabase:
    return SqliteRaw(url) if url.startswith("sqlite") else PostgresRaw(url)
