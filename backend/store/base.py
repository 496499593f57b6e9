"""The event store's one interface; ``sqlite.py`` and ``postgres.py`` implement it.

The log (DESIGN.md principle 1) is a sequence of recorded facts at dense positions 1, 2, 3...
in commit order, so a reader that has seen everything up to position ``p`` catches up with
``read(after=p)`` and can never skip an event that commits later. Appends are idempotent by
``fact.event_id`` (principle 7: a worker resends its spool after a timeout), and optimistic: an
``expected_position`` that is not the head raises ``ConcurrencyConflict``.

Crane telemetry (principle 3) lives beside the log, not in it: ``append_positions`` and
``read_positions``.
"""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from types import TracebackType
from typing import Any

from backend.domain.events import CranePosition, Fact
from backend.store.live import Subscription


@dataclass(frozen=True, slots=True)
class StoredFact:
    """A fact at its position in the log; ``fact.recorded`` is when it was committed."""

    position: int
    fact: Fact


@dataclass(frozen=True, slots=True)
class AppendResult:
    """What one ``append`` did.

    ``positions`` has one entry per fact given, in order: the new position of a fact appended
    now, or the existing position of a duplicate (already in the log, or repeated in the
    batch). ``appended`` facts were written, ``duplicates`` were not; ``head`` is the last
    position after the append.
    """

    positions: tuple[int, ...]
    appended: int
    duplicates: int
    head: int


FactInput = Fact | Mapping[str, Any]
"""A fact model, or a JSON object that ``parse_fact`` validates (raising ``BadEvent``)."""


class EventStore(ABC):
    """The append-only event log and the crane telemetry beside it."""

    # -- the log: writing ---------------------------------------------------------------

    @abstractmethod
    def append(
        self, facts: Iterable[FactInput], expected_position: int | None = None
    ) -> AppendResult:
        """Append facts in one transaction, at the positions after the head, in the given order.

        Every fact is validated first (``BadEvent``, nothing stored). Facts whose event id is
        in the log are skipped as duplicates, as are repeats within the batch; an id reused
        for other content raises ``EventIdReused``. With ``expected_position``, a head at any
        other position raises ``ConcurrencyConflict``, except when every fact of a non-empty
        batch is already stored: that is a retry of an append that succeeded, and succeeds.
        """

    # -- the log: reading ---------------------------------------------------------------

    @abstractmethod
    def head(self) -> int:
        """The position of the last committed fact; 0 for an empty log."""

    @abstractmethod
    def read_entries(self, after: int = 0, limit: int | None = None) -> list[StoredFact]:
        """Committed facts at positions greater than ``after``, in position order."""

    @abstractmethod
    def iter_between(
        self, start: datetime | None, end: datetime | None, chunk: int = 10_000
    ) -> Iterator[StoredFact]:
        """Facts with ``start <= time <= end`` (either bound open when None), streamed in
        the projection's fold order: by fact time, then by position."""

    def read(self, after: int = 0, limit: int | None = None) -> list[Fact]:
        """Committed facts after ``after``, in position order, ``recorded`` set."""
        return [entry.fact for entry in self.read_entries(after, limit)]

    def iter_all(self, chunk: int = 10_000) -> Iterator[StoredFact]:
        """The whole log in position order, read ``chunk`` rows at a time."""
        if chunk < 1:
            raise ValueError("chunk must be at least 1")
        after = 0
        while True:
            entries = self.read_entries(after, chunk)
            yield from entries
            if len(entries) < chunk:
                return
            after = entries[-1].position

    def read_entries_between(
        self, start: datetime | None, end: datetime | None
    ) -> list[StoredFact]:
        """``iter_between`` as a list."""
        return list(self.iter_between(start, end))

    def read_between(self, start: datetime | None, end: datetime | None) -> list[Fact]:
        """Facts with ``start <= time <= end``, ordered by (time, position)."""
        return [entry.fact for entry in self.iter_between(start, end)]

    # -- the log: following it live -----------------------------------------------------

    @abstractmethod
    def wait_for(self, after: int, timeout_s: float, stop: threading.Event | None = None) -> int:
        """The head as soon as it is beyond ``after``; the current head after ``timeout_s``
        or once ``stop`` is set. Raises ``StoreClosed`` if the store is closed meanwhile."""

    @abstractmethod
    def wake_waiters(self) -> None:
        """Make every ``wait_for`` re-check now (a subscription that stops calls it)."""

    @property
    @abstractmethod
    def waiters(self) -> int:
        """How many threads are blocked in ``wait_for`` right now (live subscribers)."""

    def subscribe(self, after: int = 0, chunk: int = 1_000) -> Subscription:
        """Every fact after ``after`` as it commits, forever, until ``stop()`` or ``close()``."""
        return Subscription(self, after, chunk)

    # -- telemetry ----------------------------------------------------------------------

    @abstractmethod
    def append_positions(self, positions: Sequence[CranePosition]) -> int:
        """Store crane positions; one per crane and millisecond, resends ignored.

        Returns how many rows were new."""

    @abstractmethod
    def read_positions(
        self, crane: str, start: datetime | None = None, end: datetime | None = None
    ) -> list[CranePosition]:
        """One crane's positions with ``start <= time <= end``, in time order."""

    @abstractmethod
    def latest_position(
        self, crane: str, at: datetime | None = None, since: datetime | None = None
    ) -> CranePosition | None:
        """One crane's last position at or before ``at`` (the newest if None), not older than
        ``since``; None if there is none. One indexed lookup, for the live map."""

    @abstractmethod
    def prune_positions(self, before: datetime) -> int:
        """Delete telemetry older than ``before`` (retention); returns rows deleted."""

    # -- lifetime -----------------------------------------------------------------------

    def check_schema(self) -> None:  # noqa: B027 (a store without a schema has nothing to check)
        """Raise ``SchemaNotReady`` unless the schema is at the revision this code needs, or
        ``StoreUnavailable`` when the store does not answer: readiness (``/api/ready``) asks."""

    @property
    @abstractmethod
    def url(self) -> str:
        """The database URL with any password hidden."""

    @abstractmethod
    def close(self) -> None:
        """Release connections; waiters and subscriptions end with ``StoreClosed``."""

    def __enter__(self) -> EventStore:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.url!r})"
