"""The event store's exceptions: every database library error leaves the store as one of these.

Adapters catch SQLAlchemy and driver errors at the boundary and re-raise them as the types
below with ``raise ... from exc``, so callers (the API, workers, the command line) never import a
database library to handle a failure, and the original error stays attached as ``__cause__``.

Invalid facts are not store errors: ``append`` raises ``backend.domain.events.BadEvent`` before
it touches the database, the same error the JSONL readers raise.

    StoreError
     ├── UnsupportedURL         the URL names no engine the store has an adapter for
     ├── StoreUnavailable       cannot connect, connection lost, lock wait gave up
     ├── SchemaNotReady         tables missing or not at the revision this code expects
     ├── StoreClosed            the store was closed (wait_for, subscriptions end with it)
     ├── ConcurrencyConflict    expected_position is not the head (optimistic concurrency)
     ├── EventIdReused          an event id already stored (or repeated) with other content
     ├── AppendOnlyViolation    an UPDATE, DELETE or TRUNCATE refused by the log's triggers
     ├── UnreadableEvent        a stored row no longer validates as a fact
     ├── TokenNameTaken         an API token of that name exists (names are never reused)
     └── UnknownToken           no API token has that name
"""

from __future__ import annotations


class StoreError(Exception):
    """Base of every error the event store raises."""


class UnsupportedURL(StoreError):
    """The database URL names an engine the store has no adapter for."""


class StoreUnavailable(StoreError):
    """The database cannot be reached, dropped the connection, or stayed locked too long."""


class SchemaNotReady(StoreError):
    """The database lacks the forgetrace schema or is at another revision."""


class StoreClosed(StoreError):
    """The store was closed; nothing more can be read, appended or waited for."""


class ConcurrencyConflict(StoreError):
    """An append's ``expected_position`` is not the log's head: someone else appended first."""

    def __init__(self, expected: int, actual: int) -> None:
        super().__init__(
            f"expected the log's head at position {expected}, but it is at {actual}: "
            "read the new events and decide again"
        )
        self.expected = expected
        self.actual = actual

    def __reduce__(self) -> tuple[type[ConcurrencyConflict], tuple[int, int]]:
        return (type(self), (self.expected, self.actual))


class EventIdReused(StoreError):
    """An event id that is already in the log (or earlier in the batch) with different content.

    Appends are idempotent by event id, so a resend of the same fact is a duplicate; the same
    id on a different fact is a bug in the sender and must not be silently dropped.
    """

    def __init__(self, event_id: str) -> None:
        super().__init__(f"event id {event_id!r} is already used by a fact with other content")
        self.event_id = event_id

    def __reduce__(self) -> tuple[type[EventIdReused], tuple[str]]:
        return (type(self), (self.event_id,))


class AppendOnlyViolation(StoreError):
    """The database refused to change or remove logged events (DESIGN.md principle 1)."""


class UnreadableEvent(StoreError):
    """A stored row that does not validate as a fact (a vocabulary change without an upcaster)."""


class TokenNameTaken(StoreError):
    """An API token of this name exists already, live or revoked: names are never reused."""

    def __init__(self, name: str) -> None:
        super().__init__(
            f"an API token named {name!r} exists already (names are never reused, even after "
            "a revocation): choose another name"
        )
        self.name = name

    def __reduce__(self) -> tuple[type[TokenNameTaken], tuple[str]]:
        return (type(self), (self.name,))


class UnknownToken(StoreError):
    """No API token has this name."""

    def __init__(self, name: str) -> None:
        super().__init__(f"no API token is named {name!r} (`forgetrace users token list`)")
        self.name = name

    def __reduce__(self) -> tuple[type[UnknownToken], tuple[str]]:
        return (type(self), (self.name,))


class EvidenceConflict(StoreError):
    """Evidence under a key already taken by other bytes: evidence is written once."""

    def __init__(self, event_id: str, camera: str, kind: str) -> None:
        super().__init__(
            f"evidence {kind!r} of camera {camera!r} for event {event_id} is stored already, "
            "with other content: evidence is never replaced"
        )
        self.event_id, self.camera, self.kind = event_id, camera, kind
