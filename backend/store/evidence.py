"""Evidence: the keyframes behind each recognised primitive (``schema.evidence``).

When perception logs a grasp or a release it also sends, per camera that saw it, the crane's
crop the classifier saw and that camera's whole frame. An operator checking a crane in Error
looks at them instead of walking to the bay. They are kept beside the log, keyed by the event
id, written once: a worker's resend of the same image stores nothing, and other bytes under a
key already taken are refused (``EvidenceConflict``) with nothing of the batch stored.

The registry opens its own engine on the store's URL, as the token registry does.
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass
from datetime import datetime
from typing import Literal, TypeAlias

import sqlalchemy as sa
from sqlalchemy.engine import URL, Connection, Engine

from backend.domain.timestamps import from_ms, normalize, to_ms
from backend.store.base import EventStore
from backend.store.errors import EvidenceConflict
from backend.store.factory import create_engine_for, database_url_from_env
from backend.store.schema import evidence
from backend.store.sql import (
    Clock,
    SqlEventStore,
    check_schema_revision,
    translate_errors,
    utc_now,
)
from backend.store.sqlite import write_transaction

EvidenceKind: TypeAlias = Literal["crop", "frame"]


@dataclass(frozen=True, slots=True)
class Keyframe:
    """One image of evidence."""

    event_id: str
    camera: str
    kind: EvidenceKind
    time: datetime
    """What instant of the shop the image shows."""
    jpeg: bytes


@dataclass(frozen=True, slots=True)
class KeyframeEntry:
    """A stored image as listed: everything but its bytes."""

    event_id: str
    camera: str
    kind: EvidenceKind
    time: datetime
    size: int


@dataclass(frozen=True, slots=True)
class Stored:
    stored: int
    duplicates: int


class EvidenceStore:
    def __init__(
        self, engine: Engine, *, clock: Clock | None = None, owns_engine: bool = False
    ) -> None:
        self._engine = engine
        self._clock: Clock = clock or utc_now
        self._owns_engine = owns_engine
        self._url = engine.url.render_as_string(hide_password=True)
        try:
            with translate_errors(self._url, "opening the evidence store"), engine.connect() as c:
                check_schema_revision(c, self._url)
        except BaseException:
            if owns_engine:
                engine.dispose()
            raise

    def put(self, keyframes: Sequence[Keyframe]) -> Stored:
        """Store each keyframe not stored yet, all or nothing (``EvidenceConflict``)."""
        now_ms = to_ms(normalize(self._clock()))
        stored = duplicates = 0
        with translate_errors(self._url, "storing evidence"), self._writing() as conn:
            for frame in keyframes:
                key = (frame.event_id, frame.camera, frame.kind)
                existing = conn.execute(sa.select(evidence.c.jpeg).where(*_key(*key))).first()
                if existing is not None:
                    if bytes(existing.jpeg) != frame.jpeg:
                        raise EvidenceConflict(*key)
                    duplicates += 1
                    continue
                conn.execute(
                    evidence.insert(),
                    {
                        "event_id": frame.event_id,
                        "camera": frame.camera,
                        "kind": frame.kind,
                        "time_ms": to_ms(normalize(frame.time)),
                        "jpeg": frame.jpeg,
                        "stored_ms": now_ms,
                    },
                )
                stored += 1
        return Stored(stored, duplicates)

    def entries(self, event_id: str) -> list[KeyframeEntry]:
        """The event's keyframes, by camera then kind (crop before frame)."""
        query = (
            sa.select(
                evidence.c.event_id,
                evidence.c.camera,
                evidence.c.kind,
                evidence.c.time_ms,
                sa.func.length(evidence.c.jpeg).label("size"),
            )
            .where(evidence.c.event_id == event_id)
            .order_by(evidence.c.camera, evidence.c.kind)
        )
        with translate_errors(self._url, "listing evidence"), self._engine.connect() as conn:
            return [
                KeyframeEntry(row.event_id, row.camera, row.kind, from_ms(row.time_ms), row.size)
                for row in conn.execute(query)
            ]

    def get(self, event_id: str, camera: str, kind: str) -> Keyframe | None:
        query = sa.select(evidence).where(*_key(event_id, camera, kind))
        with translate_errors(self._url, "reading evidence"), self._engine.connect() as conn:
            row = conn.execute(query).first()
        if row is None:
            return None
        return Keyframe(row.event_id, row.camera, row.kind, from_ms(row.time_ms), bytes(row.jpeg))

    def close(self) -> None:
        if self._owns_engine:
            self._engine.dispose()

    def __enter__(self) -> EvidenceStore:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _writing(self) -> AbstractContextManager[Connection]:
        return write_transaction(self._engine)


def open_evidence_store(
    url: str | URL | None = None, *, clock: Clock | None = None
) -> EvidenceStore:
    """The evidence in the database at ``url`` (default: ``FORGETRACE_DATABASE_URL``)."""
    engine = create_engine_for(url if url is not None else database_url_from_env())
    return EvidenceStore(engine, clock=clock, owns_engine=True)


def evidence_beside(store: EventStore) -> EvidenceStore:
    """The evidence in ``store``'s own database, on its engine (an in-memory SQLite too)."""
    if not isinstance(store, SqlEventStore):
        raise TypeError(f"evidence lives in an SQL database, not beside a {type(store).__name__}")
    return EvidenceStore(store.engine)


def _key(event_id: str, camera: str, kind: str) -> tuple[sa.ColumnElement[bool], ...]:
    return (evidence.c.event_id == event_id, evidence.c.camera == camera, evidence.c.kind == kind)
