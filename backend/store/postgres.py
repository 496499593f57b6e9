"""The PostgreSQL adapter (psycopg 3): the production store (DESIGN.md principle 6).

- Appends take ``LOCK TABLE events IN EXCLUSIVE MODE`` inside the insert transaction, as
  pyeventsourcing's recorder does: appenders queue up, readers (ACCESS SHARE) are not blocked,
  and since the head is read under the lock, commit order is position order. ``lock_timeout``
  bounds the wait (``StoreUnavailable`` after ``LOCK_TIMEOUT_S``).
- Each append sends ``NOTIFY forgetrace_events, '<head>'`` in its transaction; PostgreSQL
  delivers it at commit. One listener thread per store holds a dedicated autocommit psycopg
  connection that LISTENs, and wakes this process's waiters on every notification, whichever
  process appended. It reconnects with back-off; while it is down, and as a safety net for a
  notification missed during a reconnect, waiters re-read the head every ``poll_interval_s``.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import psycopg
import sqlalchemy as sa
from sqlalchemy.dialects.postgresql import insert as postgres_insert
from sqlalchemy.engine import URL, Connection, Engine

from backend.store.schema import crane_positions
from backend.store.sql import Clock, SqlEventStore

CHANNEL = "forgetrace_events"
LOCK_TIMEOUT_S = 30
DEFAULT_POLL_INTERVAL_S = 1.0
_LISTENER_READY_TIMEOUT_S = 5.0
_STOP_CHECK_S = 0.2  # how long close() may wait for the listener thread to notice


def create_postgres_engine(url: URL) -> Engine:
    # pre_ping: a pooled connection that died with a server restart is replaced, not reused.
    return sa.create_engine(url, pool_pre_ping=True, pool_size=5, max_overflow=20)


class NotificationListener:
    """A thread that LISTENs on the log's channel and calls ``on_notify`` for each message."""

    def __init__(
        self, connect: Callable[[], psycopg.Connection[Any]], on_notify: Callable[[], None]
    ) -> None:
        self._connect = connect
        self._on_notify = on_notify
        self._ready = threading.Event()
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    def ensure_started(self) -> bool:
        """True while LISTEN is in effect. The first call starts the thread and waits (a few
        seconds at most) for it to listen; later calls never wait."""
        with self._lock:
            if self._thread is not None:
                return self._ready.is_set()
            self._thread = threading.Thread(target=self._run, name="forgetrace-listen", daemon=True)
            self._thread.start()
        return self._ready.wait(_LISTENER_READY_TIMEOUT_S)

    def stop(self) -> None:
        self._stopping.set()
        with self._lock:
            thread = self._thread
        if thread is not None:
            thread.join(timeout=5.0)

    def _run(self) -> None:
        backoff_s = 0.5
        while not self._stopping.is_set():
            try:
                with self._connect() as connection:
                    connection.execute(f"LISTEN {CHANNEL}")
                    self._ready.set()
                    # Anything committed while we were not listening: let waiters re-check.
                    self._on_notify()
                    backoff_s = 0.5
                    while not self._stopping.is_set():
                        for _ in connection.notifies(timeout=_STOP_CHECK_S):
                            self._on_notify()
            except (psycopg.Error, OSError):
                self._ready.clear()
                self._stopping.wait(backoff_s)
                backoff_s = min(backoff_s * 2, 10.0)
        self._ready.clear()


class PostgresEventStore(SqlEventStore):
    def __init__(
        self,
        url: URL,
        *,
        clock: Clock | None = None,
        poll_interval_s: float | None = None,
        engine: Engine | None = None,
    ) -> None:
        engine = engine or create_postgres_engine(url)
        super().__init__(
            engine, clock=clock, poll_interval_s=poll_interval_s or DEFAULT_POLL_INTERVAL_S
        )
        args, kwargs = engine.dialect.create_connect_args(engine.url)
        self._listener = NotificationListener(
            lambda: psycopg.connect(*args, **kwargs, autocommit=True), self._watch.notify
        )

    def _begin_append(self, connection: Connection) -> None:
        connection.exec_driver_sql(
            f"SET LOCAL lock_timeout = '{LOCK_TIMEOUT_S}s'; LOCK TABLE events IN EXCLUSIVE MODE"
        )

    def _announce(self, connection: Connection, head: int) -> None:
        connection.execute(
            sa.text("SELECT pg_notify(:channel, :head)"), {"channel": CHANNEL, "head": str(head)}
        )

    def _prepare_wait(self) -> None:
        # If the listener cannot connect, waiters still work by polling the head.
        self._listener.ensure_started()

    def _insert_positions(self) -> sa.Insert:
        return postgres_insert(crane_positions).on_conflict_do_nothing()

    def close(self) -> None:
        self._listener.stop()
        super().close()
