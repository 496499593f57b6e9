"""The backend's live projection: the pure ``Projection`` kept in step with the event store.

It reads the log by position and folds each batch in the canonical (time, position) order. A
batch holding a fact older than what is already folded (perception reports seconds late, two
cranes interleave) rewinds the projection to the latest snapshot before it and re-folds, from
the store, every fact after that snapshot up to the batch's last position; facts committed later
are read by the next batch, so none is folded twice or skipped.

"State at t" folds the nearest snapshot with the facts between it and t; the current view adds
the cranes' latest telemetry (principle 3: positions between events, no state transitions).
"""

from __future__ import annotations

import logging
import threading
from datetime import datetime, timedelta

from backend.domain.events import CranePosition, DerivedEvent, WorkpieceRegistered
from backend.domain.fsm import Rejected, ShopState, apply
from backend.domain.projection import FoldKey, Projection, fold, overlay_positions
from backend.domain.site import Site
from backend.store.base import EventStore, StoredFact
from backend.store.errors import StoreClosed

log = logging.getLogger(__name__)

TELEMETRY_HORIZON = timedelta(minutes=2)
"""Telemetry older than this before the instant shown is stale: the crane shows its last event."""


class LiveProjector:
    def __init__(self, store: EventStore, site: Site, snapshot_every: int = 1_000) -> None:
        self.store = store
        self.site = site
        self.projection = Projection(site, snapshot_every=snapshot_every)
        self.position = 0
        """The last log position folded."""
        self._registered: dict[str, datetime] = {}
        """Each workpiece's earliest registration time: where its history starts."""
        self._lock = threading.Lock()

    def catch_up(self, batch: int = 5_000) -> int:
        """Fold everything committed so far; returns how many facts were read."""
        total = 0
        while True:
            entries = self.store.read_entries(self.position, batch)
            if not entries:
                return total
            with self._lock:
                self._fold_batch(entries)
            total += len(entries)

    def _fold_batch(self, entries: list[StoredFact]) -> None:
        # catch_up runs in the follower thread and in request threads (a command folds up to
        # the head before it checks): a batch read before another thread folded it is skipped.
        entries = [entry for entry in entries if entry.position > self.position]
        if not entries:
            return
        ordered = sorted(entries, key=lambda e: (e.fact.time, e.position))
        last = self.projection.last_key
        first_key: FoldKey = (ordered[0].fact.time, ordered[0].position)
        upto = entries[-1].position
        if last is not None and first_key <= last:
            since = self.projection.rewind(first_key)
            start = since[0] if since is not None else None
            for entry in self.store.iter_between(start, None):
                key = (entry.fact.time, entry.position)
                if entry.position <= upto and (since is None or key > since):
                    self._apply(entry)
        else:
            for entry in ordered:
                self._apply(entry)
        self.position = upto

    def _apply(self, entry: StoredFact) -> None:
        self.projection.apply(entry.fact, entry.position)
        fact = entry.fact
        if isinstance(fact, WorkpieceRegistered):
            # Facts are never removed, so the earliest time seen stays right across rewinds.
            known = self._registered.get(fact.workpiece)
            if known is None or fact.time < known:
                self._registered[fact.workpiece] = fact.time

    def follow(self, stop: threading.Event, poll_s: float = 1.0) -> None:
        """Fold new facts as they commit, until ``stop`` is set or the store closes."""
        try:
            while not stop.is_set():
                self.catch_up()
                self.store.wait_for(self.position, poll_s, stop)
        except StoreClosed:
            return
        except Exception:  # keep the API answering; the log is intact, a restart refolds
            log.exception("live projection stopped")
            raise

    # -- answering ------------------------------------------------------------------------

    def folded(self) -> tuple[ShopState, int]:
        """A copy of the folded state (no telemetry overlay) and the last log position in it:
        what a command is checked against and appended after."""
        with self._lock:
            return self.projection.state.copy(), self.position

    def derived_since(self, after: int, upto: int) -> list[tuple[StoredFact, list[DerivedEvent]]]:
        """Each fact at a position in (``after``, ``upto``] with the events it derives, in
        position order.

        A fact's derived events depend on the facts folded before it in time order, old ones
        included, so this folds again from the latest snapshot before the earliest of them.
        """
        entries = self.store.read_entries(after, max(upto - after, 0))
        if not entries:
            return []
        earliest = min(entry.fact.time for entry in entries)
        with self._lock:
            # Times are whole milliseconds: a snapshot at or before earliest - 1 ms folded
            # none of the facts asked about.
            snapshot, key = self.projection.snapshot_at(earliest - timedelta(milliseconds=1))
        start = key[0] if key is not None else None
        found: dict[int, tuple[StoredFact, list[DerivedEvent]]] = {}
        for entry in self.store.iter_between(start, None):
            if entry.position > upto or (
                key is not None and (entry.fact.time, entry.position) <= key
            ):
                continue
            try:
                derived = apply(snapshot, entry.fact, self.site)
            except Rejected:
                derived = []
            if entry.position > after:
                found[entry.position] = (entry, derived)
        return [found[position] for position in sorted(found)]

    def derive_window(
        self, start: datetime | None, end: datetime | None, upto: int | None = None
    ) -> list[tuple[StoredFact, list[DerivedEvent]]]:
        """Each fact with ``start <= time <= end`` and position at most ``upto`` (default: the
        folded position), in fold order, with the events it derives on the log up to ``upto``.

        Folds from the latest snapshot before ``start``: the cost is the facts in the window
        plus at most one snapshot interval, not the log. Facts later than ``end`` cannot change
        what an earlier one derives (they fold after it), so the fold stops there.
        """
        with self._lock:
            basis = self.position if upto is None else upto
            if start is None:
                snapshot, key = ShopState.initial(self.site), None
            else:
                # Times are whole milliseconds: a snapshot at or before start - 1 ms folded
                # none of the window's facts.
                snapshot, key = self.projection.snapshot_at(start - timedelta(milliseconds=1))
        found: list[tuple[StoredFact, list[DerivedEvent]]] = []
        for entry in self.store.iter_between(key[0] if key is not None else None, end):
            if entry.position > basis or (
                key is not None and (entry.fact.time, entry.position) <= key
            ):
                continue
            try:
                derived = apply(snapshot, entry.fact, self.site)
            except Rejected:
                derived = []
            if start is None or entry.fact.time >= start:
                found.append((entry, derived))
        return found

    def derived_of(self, entries: list[StoredFact]) -> dict[int, list[DerivedEvent]]:
        """The events each of ``entries`` derives, by position, on the log up to the later of
        the folded position and the entries' own (a page read from the store may be ahead of
        the projection by a few facts)."""
        if not entries:
            return {}
        wanted = {entry.position for entry in entries}
        upto = max(self.position, max(wanted))
        window = self.derive_window(
            min(entry.fact.time for entry in entries),
            max(entry.fact.time for entry in entries),
            upto,
        )
        return {entry.position: derived for entry, derived in window if entry.position in wanted}

    def registered_at(self, workpiece: str) -> datetime | None:
        """When ``workpiece`` was first registered, among the facts folded; None if never."""
        with self._lock:
            return self._registered.get(workpiece)

    def current(self) -> ShopState:
        """The folded state with each crane at its latest (fresh) telemetry position."""
        return self.view()[0]

    def view(self) -> tuple[ShopState, int]:
        """``current()`` and the last log position folded into it (a command's ``based_on``)."""
        with self._lock:
            folded_at = self.projection.state.at
        positions = self._latest_positions(None, folded_at)  # store I/O: outside the lock
        with self._lock:
            # overlay_positions returns a copy
            return overlay_positions(self.projection.state, positions), self.position

    def state_at(self, at: datetime) -> ShopState:
        """The state at a past (or future) instant: time travel."""
        with self._lock:
            snapshot, key = self.projection.snapshot_at(at)
            upto = self.position
        start = key[0] if key is not None else None
        tail = [
            entry.fact
            for entry in self.store.iter_between(start, at)
            if entry.position <= upto and (key is None or (entry.fact.time, entry.position) > key)
        ]
        state = fold(tail, self.site, initial=snapshot, until=at, derive=False).state
        shown = overlay_positions(state, self._latest_positions(at, state.at))
        shown.at = at
        return shown

    def _latest_positions(
        self, at: datetime | None, folded_at: datetime | None
    ) -> dict[str, CranePosition]:
        """Each crane's telemetry at ``at`` (or the newest), unless it is stale."""
        latest: dict[str, CranePosition] = {}
        for crane_id in self.site.crane_ids:
            if at is not None:
                since: datetime | None = at - TELEMETRY_HORIZON
            else:
                since = None if folded_at is None else folded_at - TELEMETRY_HORIZON
            position = self.store.latest_position(crane_id, at, since)
            if position is not None:
                latest[crane_id] = position
        return latest
