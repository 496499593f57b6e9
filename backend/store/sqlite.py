"""The SQLite adapter: the embedded default (DESIGN.md principle 6).

- Appends run in ``BEGIN IMMEDIATE`` transactions: SQLite's one write lock is taken before the
  head is read, so concurrent appenders (threads or processes) queue up behind it, waiting up
  to ``BUSY_TIMEOUT_S``. pysqlite's own transaction handling is switched off (it would start
  deferred transactions, which fail instead of waiting when they need to write), and
  SQLAlchemy's ``begin`` emits our BEGIN, as the SQLAlchemy SQLite dialect documents.
- WAL journal: readers never block the writer, and see only committed transactions.
- ``synchronous = FULL``: an acknowledged append survives a power cut (a worker deletes its
  spool once the append returns, so losing it would lose the fact).
- Waiters in other processes learn of appends by polling the head every ``poll_interval_s``
  (SQLite has no notification channel); waiters in this process are woken at once.
- ``sqlite://`` (in memory) shares one connection, so the store serialises its use.
"""

from __future__ import annotations

import sqlite3
import threading
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import Any

import sqlalchemy as sa
from sqlalchemy import event
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.engine import URL, Connection, Engine
from sqlalchemy.pool import StaticPool

from backend.store.schema import crane_positions
from backend.store.sql import Clock, SqlEventStore

BUSY_TIMEOUT_S = 30.0
DEFAULT_POLL_INTERVAL_S = 0.1
BEGIN_OPTION = "forgetrace_sqlite_begin"
"""Execution option naming the BEGIN mode for a connection's next transaction."""


@contextmanager
def write_transaction(engine: Engine) -> Iterator[Connection]:
    """A connection in a write transaction on ``engine``, whatever its dialect (SQLite: BEGIN
    IMMEDIATE, so a writer waits its turn instead of failing on a lock upgrade)."""
    with engine.connect() as conn:
        if engine.dialect.name == "sqlite":
            conn.execution_options(**{BEGIN_OPTION: "IMMEDIATE"})
        with conn.begin():
            yield conn


def is_memory(url: URL) -> bool:
    return url.database in (None, "", ":memory:") or url.query.get("mode") == "memory"


def create_sqlite_engine(url: URL) -> Engine:
    """An engine with the store's pragmas and explicit BEGIN; creates the file's folder."""
    memory = is_memory(url)
    if not memory and url.database is not None:
        Path(url.database).expanduser().parent.mkdir(parents=True, exist_ok=True)
    options: dict[str, Any] = {"connect_args": {"check_same_thread": False}}
    if memory:
        options["poolclass"] = StaticPool
    engine = sa.create_engine(url, **options)

    @event.listens_for(engine, "connect")
    def _configure(dbapi_connection: sqlite3.Connection, _record: object) -> None:
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        try:
            if not memory:
                cursor.execute("PRAGMA journal_mode = WAL")
            cursor.execute("PRAGMA synchronous = FULL")
            cursor.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
        finally:
            cursor.close()

    @event.listens_for(engine, "begin")
    def _begin(connection: Connection) -> None:
        mode = connection.get_execution_options().get(BEGIN_OPTION, "DEFERRED")
        connection.exec_driver_sql(f"BEGIN {mode}")

    return engine


class SqliteEventStore(SqlEventStore):
    def __init__(
        self,
        url: URL,
        *,
        clock: Clock | None = None,
        poll_interval_s: float | None = None,
        engine: Engine | None = None,
    ) -> None:
        self._memory_lock = threading.RLock() if is_memory(url) else None
        super().__init__(
            engine or create_sqlite_engine(url),
            clock=clock,
            poll_interval_s=poll_interval_s or DEFAULT_POLL_INTERVAL_S,
        )

    @contextmanager
    def _connection(self, *, for_append: bool = False) -> Iterator[Connection]:
        with self._memory_lock or nullcontext(), super()._connection() as connection:
            if for_append:
                connection.execution_options(**{BEGIN_OPTION: "IMMEDIATE"})
            yield connection

    def _begin_append(self, connection: Connection) -> None:
        # BEGIN IMMEDIATE (asked for in _connection) already holds the write lock.
        pass

    def _insert_positions(self) -> sa.Insert:
        return sqlite_insert(crane_positions).on_conflict_do_nothing()
