"""What both SQL adapters share: appends, reads, telemetry, error translation.

An append is one transaction that first takes the log's write lock (the adapter says how:
``_begin_append``), then reads the head, looks up the batch's event ids, and inserts the new
facts at ``head + 1, head + 2, ...``. Holding the lock from the head read to the commit makes
positions gap-free and commit order equal to position order, so a reader that has seen position
``p`` and asks for ``position > p`` can never miss a fact that commits later (the bug Marten
shipped, NOTES.md "Event stores"). Readers take no lock and see only committed rows.

Library errors become ``backend.store.errors`` types here (``translate_errors``), with the
driver's first line as the message and the URL's password hidden.
"""

from __future__ import annotations

import threading
from abc import abstractmethod
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from datetime import UTC, datetime
from typing import Any

import sqlalchemy as sa
from sqlalchemy.engine import Connection, Engine

from backend.domain.events import BadEvent, CranePosition
from backend.domain.timestamps import normalize, to_ms
from backend.store.base import AppendResult, EventStore, FactInput, StoredFact
from backend.store.codec import (
    EncodedFact,
    as_fact,
    decode_fact,
    decode_position,
    encode_fact,
    encode_position,
    time_bounds_ms,
)
from backend.store.errors import (
    AppendOnlyViolation,
    ConcurrencyConflict,
    EventIdReused,
    SchemaNotReady,
    StoreClosed,
    StoreError,
    StoreUnavailable,
)
from backend.store.live import HeadWatch
from backend.store.schema import SCHEMA_REVISION, crane_positions, events

Clock = Callable[[], datetime]

APPEND_ONLY_MARKER = "the event log is append-only"
"""Part of the message every append-only trigger raises (see migrations/versions/0001)."""

# Event ids are looked up in chunks: SQLite builds before 3.32 allow 999 bound parameters.
_LOOKUP_CHUNK = 500


def utc_now() -> datetime:
    return datetime.now(UTC)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def translate(exc: sa.exc.SQLAlchemyError, url: str, action: str) -> StoreError:
    """The store error for a SQLAlchemy or driver error raised while doing ``action``."""
    original = exc.orig if isinstance(exc, sa.exc.DBAPIError) else exc
    detail = _first_line(original) if original is not None else _first_line(exc)
    lowered = detail.lower()
    if APPEND_ONLY_MARKER in lowered:
        return AppendOnlyViolation(detail)
    if "no such table" in lowered or ("relation" in lowered and "does not exist" in lowered):
        return SchemaNotReady(
            f"{url} has no forgetrace schema ({detail}): run `forgetrace db upgrade --url URL`"
        )
    if isinstance(exc, sa.exc.DBAPIError) and (
        exc.connection_invalidated
        or isinstance(exc, sa.exc.OperationalError | sa.exc.InterfaceError)
    ):
        return StoreUnavailable(f"{action} on {url} failed: {detail}")
    if isinstance(exc, sa.exc.TimeoutError):
        return StoreUnavailable(f"{action} on {url}: no free database connection ({detail})")
    return StoreError(f"{action} on {url} failed: {detail}")


@contextmanager
def translate_errors(url: str, action: str) -> Iterator[None]:
    try:
        yield
    except sa.exc.SQLAlchemyError as exc:
        raise translate(exc, url, action) from exc


def check_schema_revision(conn: Connection, url: str) -> None:
    """``SchemaNotReady`` unless the database is at ``SCHEMA_REVISION``, the one this code uses."""
    revision = None
    if sa.inspect(conn).has_table("alembic_version"):
        revision = conn.execute(sa.text("SELECT version_num FROM alembic_version")).scalar()
    if revision != SCHEMA_REVISION:
        found = "no forgetrace schema" if revision is None else f"schema revision {revision}"
        raise SchemaNotReady(
            f"{url} has {found}, this version of forgetrace needs revision "
            f"{SCHEMA_REVISION}: run `forgetrace db upgrade --url URL`"
        )


class SqlEventStore(EventStore):
    """The event store over a SQLAlchemy engine; adapters add locking and notifications."""

    def __init__(self, engine: Engine, *, clock: Clock | None, poll_interval_s: float) -> None:
        self._engine = engine
        self._clock: Clock = clock or utc_now
        self._watch = HeadWatch(poll_interval_s)
        self._url = engine.url.render_as_string(hide_password=True)
        try:
            self._check_schema()
        except BaseException:
            engine.dispose()
            raise

    @property
    def engine(self) -> Engine:
        """The engine, for the tables that live beside the log (``backend.store.evidence``)."""
        return self._engine

    # -- adapter hooks ------------------------------------------------------------------

    @abstractmethod
    def _begin_append(self, connection: Connection) -> None:
        """Take the log's write lock inside the append transaction, before the head is read."""

    def _announce(self, connection: Connection, head: int) -> None:
        """Tell other processes, inside the append transaction, that the head moved."""

    def _prepare_wait(self) -> None:
        """Make sure commits elsewhere will wake this process's waiters (PostgreSQL listens)."""

    @contextmanager
    def _connection(self, *, for_append: bool = False) -> Iterator[Connection]:
        """A pooled connection; ``for_append`` where its transaction will append."""
        if self._watch.closed:
            raise StoreClosed(f"the event store on {self._url} is closed")
        with self._engine.connect() as connection:
            yield connection

    # -- schema -------------------------------------------------------------------------

    def check_schema(self) -> None:
        self._check_schema()

    def _check_schema(self) -> None:
        with translate_errors(self._url, "opening the event store"), self._connection() as conn:
            check_schema_revision(conn, self._url)

    # -- writing ------------------------------------------------------------------------

    def append(
        self, facts: Iterable[FactInput], expected_position: int | None = None
    ) -> AppendResult:
        if expected_position is not None and expected_position < 0:
            raise ValueError("expected_position must be 0 (an empty log) or a position")
        # Validate and encode everything before touching the database: a bad fact stores
        # nothing, and the transaction holding the lock stays short.
        encoded = [encode_fact(as_fact(value)) for value in facts]
        unique: dict[str, EncodedFact] = {}
        for item in encoded:
            earlier = unique.setdefault(item.event_id, item)
            if earlier.data != item.data:
                raise EventIdReused(item.event_id)
        with (
            translate_errors(self._url, "appending to the log"),
            self._connection(for_append=True) as conn,
            conn.begin(),
        ):
            self._begin_append(conn)
            head = self._head(conn)
            stored = self._stored_with_ids(conn, list(unique))
            for event_id, (_, data) in stored.items():
                if unique[event_id].data != data:
                    raise EventIdReused(event_id)
            fresh = [item for event_id, item in unique.items() if event_id not in stored]
            # A batch whose facts are all stored is the retry of an append that succeeded.
            if expected_position not in (None, head) and (fresh or not encoded):
                raise ConcurrencyConflict(expected_position, head)
            positions = {event_id: position for event_id, (position, _) in stored.items()}
            if fresh:
                recorded_ms = to_ms(normalize(self._clock()))
                rows = []
                for offset, item in enumerate(fresh, start=1):
                    positions[item.event_id] = head + offset
                    rows.append(_event_row(head + offset, recorded_ms, item))
                conn.execute(events.insert(), rows)
                head += len(fresh)
                self._announce(conn, head)
        if fresh:
            self._watch.notify()
        return AppendResult(
            positions=tuple(positions[item.event_id] for item in encoded),
            appended=len(fresh),
            duplicates=len(encoded) - len(fresh),
            head=head,
        )

    @staticmethod
    def _head(conn: Connection) -> int:
        head = conn.execute(sa.select(sa.func.max(events.c.position))).scalar()
        return int(head or 0)

    @staticmethod
    def _stored_with_ids(conn: Connection, event_ids: list[str]) -> dict[str, tuple[int, str]]:
        found: dict[str, tuple[int, str]] = {}
        for start in range(0, len(event_ids), _LOOKUP_CHUNK):
            chunk = event_ids[start : start + _LOOKUP_CHUNK]
            query = sa.select(events.c.event_id, events.c.position, events.c.data).where(
                events.c.event_id.in_(chunk)
            )
            for event_id, position, data in conn.execute(query):
                found[event_id] = (position, data)
        return found

    # -- reading ------------------------------------------------------------------------

    def head(self) -> int:
        with translate_errors(self._url, "reading the head"), self._connection() as conn:
            return self._head(conn)

    def read_entries(self, after: int = 0, limit: int | None = None) -> list[StoredFact]:
        query = (
            sa.select(events.c.position, events.c.recorded_ms, events.c.data)
            .where(events.c.position > after)
            .order_by(events.c.position)
        )
        if limit is not None:
            query = query.limit(limit)
        with translate_errors(self._url, "reading the log"), self._connection() as conn:
            rows = conn.execute(query).all()
        return [StoredFact(p, decode_fact(data, recorded_ms, p)) for p, recorded_ms, data in rows]

    def iter_between(
        self, start: datetime | None, end: datetime | None, chunk: int = 10_000
    ) -> Iterator[StoredFact]:
        if chunk < 1:
            raise ValueError("chunk must be at least 1")
        start_ms, end_ms = time_bounds_ms(start, end)
        base = sa.select(events.c.time_ms, events.c.position, events.c.recorded_ms, events.c.data)
        if start_ms is not None:
            base = base.where(events.c.time_ms >= start_ms)
        if end_ms is not None:
            base = base.where(events.c.time_ms <= end_ms)
        base = base.order_by(events.c.time_ms, events.c.position).limit(chunk)
        last: tuple[int, int] | None = None
        while True:
            # Keyset pagination on the (time_ms, position) index: each chunk starts exactly
            # after the last row handed out, however many facts share a millisecond.
            query = base
            if last is not None:
                query = query.where(sa.tuple_(events.c.time_ms, events.c.position) > last)
            with translate_errors(self._url, "reading the log by time"), self._connection() as conn:
                rows = conn.execute(query).all()
            for _, position, recorded_ms, data in rows:
                yield StoredFact(position, decode_fact(data, recorded_ms, position))
            if len(rows) < chunk:
                return
            last = (rows[-1][0], rows[-1][1])

    # -- following ----------------------------------------------------------------------

    def wait_for(self, after: int, timeout_s: float, stop: threading.Event | None = None) -> int:
        self._prepare_wait()
        return self._watch.wait(after, timeout_s, self.head, stop)

    def wake_waiters(self) -> None:
        self._watch.notify()

    @property
    def waiters(self) -> int:
        return self._watch.waiters

    # -- telemetry ----------------------------------------------------------------------

    @abstractmethod
    def _insert_positions(self) -> sa.Insert:
        """An INSERT into crane_positions that skips rows whose (crane, time) is stored."""

    def append_positions(self, positions: Sequence[CranePosition]) -> int:
        rows = [encode_position(_as_position(value)) for value in positions]
        if not rows:
            return 0
        # RETURNING yields only the rows the conflict clause let through.
        query = self._insert_positions().returning(crane_positions.c.time_ms)
        with (
            translate_errors(self._url, "appending telemetry"),
            self._connection() as conn,
            conn.begin(),
        ):
            return len(conn.execute(query, rows).all())

    def read_positions(
        self, crane: str, start: datetime | None = None, end: datetime | None = None
    ) -> list[CranePosition]:
        start_ms, end_ms = time_bounds_ms(start, end)
        query = sa.select(crane_positions).where(crane_positions.c.crane == crane)
        if start_ms is not None:
            query = query.where(crane_positions.c.time_ms >= start_ms)
        if end_ms is not None:
            query = query.where(crane_positions.c.time_ms <= end_ms)
        query = query.order_by(crane_positions.c.time_ms)
        with translate_errors(self._url, "reading telemetry"), self._connection() as conn:
            rows = conn.execute(query).mappings().all()
        return [decode_position(row) for row in rows]

    def latest_position(
        self, crane: str, at: datetime | None = None, since: datetime | None = None
    ) -> CranePosition | None:
        at_ms, _ = time_bounds_ms(at, None)
        since_ms, _ = time_bounds_ms(since, None)
        query = sa.select(crane_positions).where(crane_positions.c.crane == crane)
        if at_ms is not None:
            query = query.where(crane_positions.c.time_ms <= at_ms)
        if since_ms is not None:
            query = query.where(crane_positions.c.time_ms >= since_ms)
        query = query.order_by(crane_positions.c.time_ms.desc()).limit(1)
        with translate_errors(self._url, "reading telemetry"), self._connection() as conn:
            row = conn.execute(query).mappings().first()
        return None if row is None else decode_position(row)

    def prune_positions(self, before: datetime) -> int:
        before_ms, _ = time_bounds_ms(before, None)
        query = sa.delete(crane_positions).where(crane_positions.c.time_ms < before_ms)
        with (
            translate_errors(self._url, "pruning telemetry"),
            self._connection() as conn,
            conn.begin(),
        ):
            return int(conn.execute(query).rowcount)

    # -- lifetime -----------------------------------------------------------------------

    @property
    def url(self) -> str:
        return self._url

    def close(self) -> None:
        self._watch.close()
        self._engine.dispose()


def _event_row(position: int, recorded_ms: int, item: EncodedFact) -> dict[str, Any]:
    return {
        "position": position,
        "event_id": item.event_id,
        "type": item.type,
        "time_ms": item.time_ms,
        "recorded_ms": recorded_ms,
        "data": item.data,
    }


def _as_position(value: object) -> CranePosition:
    fact = as_fact(value)
    if not isinstance(fact, CranePosition):
        raise BadEvent(f"telemetry takes CranePosition facts, got {fact.type}")
    return fact
