"""The projection: the shop's state as a deterministic fold of the recorded facts.

DESIGN.md principle 1. Facts are folded in their canonical order: by ``time`` (when it happened
on the floor), ties broken by their sequence number (the log position, or the line in a file),
because perception reports an instant seconds after it happened and two cranes' reports
interleave. The state at instant t is the fold of every fact with ``time <= t``.

``fold`` is the plain function. ``Projection`` is the incremental form the backend keeps in
memory: it folds facts as they arrive, takes a snapshot every N facts, answers "state at t" from
the nearest snapshot plus the tail, and, when a fact arrives whose time precedes facts already
folded, tells its caller where to rewind to (the caller re-reads the facts after that point from
the store, which this pure module never touches).
"""

from __future__ import annotations

import bisect
import hashlib
import json
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

from backend.domain.events import CranePosition, DerivedEvent, Fact
from backend.domain.fsm import Rejected, ShopState, apply
from backend.domain.site import Site
from backend.domain.state import CraneState, WorkpieceState
from backend.domain.timestamps import format_time

FoldKey = tuple[datetime, int]
"""(time, sequence): the canonical order of facts."""


@dataclass(frozen=True, slots=True)
class Rejection:
    """A fact the FSM could not apply, and why (it derives nothing and changes nothing)."""

    fact: Fact
    reason: str


@dataclass(slots=True)
class FoldResult:
    state: ShopState
    derived: list[DerivedEvent] = field(default_factory=list)
    rejections: list[Rejection] = field(default_factory=list)


def canonical_order(facts: Iterable[Fact]) -> list[Fact]:
    """Facts sorted by time; a stable sort, so equal times keep their given order."""
    return sorted(facts, key=lambda fact: fact.time)


def fold(
    facts: Iterable[Fact],
    site: Site,
    initial: ShopState | None = None,
    until: datetime | None = None,
    derive: bool = True,
) -> FoldResult:
    """Fold facts, given in canonical order, onto ``initial`` (a copy; never modified).

    With ``until``, facts later than it are skipped: the state at that instant. With
    ``derive=False`` only the state is computed (``derived`` stays empty), twice as fast.
    """
    state = initial.copy() if initial is not None else ShopState.initial(site)
    result = FoldResult(state)
    for fact in facts:
        if until is not None and fact.time > until:
            continue
        try:
            result.derived.extend(apply(state, fact, site, derive))
        except Rejected as exc:
            result.rejections.append(Rejection(fact, str(exc)))
    return result


class OutOfOrder(ValueError):
    """A fact whose key precedes the last folded one: the caller must ``rewind`` and re-feed."""

    def __init__(self, key: FoldKey, last: FoldKey) -> None:
        super().__init__(f"fact at {format_time(key[0])} (#{key[1]}) precedes the last folded one")
        self.key = key
        self.last = last


class Projection:
    """The live, incrementally folded state, with snapshots for fast time travel."""

    def __init__(
        self,
        site: Site,
        snapshot_every: int = 1_000,
        on_derived: Callable[[DerivedEvent], None] | None = None,
    ) -> None:
        if snapshot_every < 1:
            raise ValueError("snapshot_every must be at least 1")
        self.site = site
        self.snapshot_every = snapshot_every
        self.on_derived = on_derived
        self.state = ShopState.initial(site)
        self.last_key: FoldKey | None = None
        self.folded = 0
        self.rejections: list[Rejection] = []
        self._snapshot_keys: list[FoldKey] = []
        self._snapshots: list[ShopState] = []

    def apply(self, fact: Fact, seq: int) -> list[DerivedEvent]:
        """Fold one fact; raises ``OutOfOrder`` if it belongs before what is already folded.

        Returns the derived events if the projection has an ``on_derived`` listener (building
        them costs half the fold's time), else an empty list.
        """
        key = (fact.time, seq)
        if self.last_key is not None and key <= self.last_key:
            raise OutOfOrder(key, self.last_key)
        try:
            derived = apply(self.state, fact, self.site, derive=self.on_derived is not None)
        except Rejected as exc:
            self.rejections.append(Rejection(fact, str(exc)))
            derived = []
        self.last_key = key
        self.folded += 1
        if self.folded % self.snapshot_every == 0:
            self._snapshot_keys.append(key)
            self._snapshots.append(self.state.copy())
        if self.on_derived is not None:
            for event in derived:
                self.on_derived(event)
        return derived

    def rewind(self, key: FoldKey) -> FoldKey | None:
        """Go back to the latest snapshot before ``key``; forget everything after it.

        Returns the snapshot's key: the caller re-feeds every fact whose key is greater (all of
        them if ``None``). Snapshots are dropped with the state they summarised.
        """
        index = bisect.bisect_left(self._snapshot_keys, key)
        del self._snapshot_keys[index:]
        del self._snapshots[index:]
        self.rejections = [r for r in self.rejections if r.fact.time < key[0]]
        if not self._snapshots:
            self.state = ShopState.initial(self.site)
            self.last_key = None
            self.folded = 0
            return None
        self.state = self._snapshots[-1].copy()
        self.last_key = self._snapshot_keys[-1]
        self.folded = len(self._snapshots) * self.snapshot_every
        return self.last_key

    def snapshot_at(self, at: datetime) -> tuple[ShopState, FoldKey | None]:
        """A copy of the latest snapshot taken at or before ``at``, and its key.

        ``state_at(at)`` is this snapshot folded with the facts whose key is greater than the
        snapshot's and whose time is at most ``at``.
        """
        index = bisect.bisect_right(self._snapshot_keys, (at, _MAX_SEQ))
        if index == 0:
            return ShopState.initial(self.site), None
        return self._snapshots[index - 1].copy(), self._snapshot_keys[index - 1]

    def state_at(self, at: datetime, tail: Iterable[Fact]) -> ShopState:
        """The state at ``at``, from the snapshot ``snapshot_at(at)`` and its tail of facts."""
        snapshot, _ = self.snapshot_at(at)
        return fold(tail, self.site, initial=snapshot, until=at, derive=False).state


_MAX_SEQ = 2**63


def crane_json(crane: CraneState) -> dict[str, Any]:
    """One crane as the "Replay state" of DESIGN.md shows it."""
    return {
        "state": crane.status,
        "workpiece": crane.workpiece,
        "x": crane.x,
        "y": crane.y,
        "z": crane.z,
    }


def workpiece_json(piece: WorkpieceState, site: Site) -> dict[str, Any]:
    """One workpiece as the "Replay state" of DESIGN.md shows it, with its region."""
    region = site.region_at(piece.x, piece.y)
    return {
        "state": piece.status,
        "crane": piece.crane,
        "x": piece.x,
        "y": piece.y,
        "z": piece.z,
        "region": region.name if region is not None else None,
    }


def state_json(state: ShopState, site: Site, at: datetime | None = None) -> dict[str, Any]:
    """The "Replay state" of DESIGN.md: what ``forgetrace replay`` prints."""
    moment = at if at is not None else state.at
    cranes = {crane_id: crane_json(crane) for crane_id, crane in sorted(state.cranes.items())}
    workpieces = {
        piece_id: workpiece_json(piece, site)
        for piece_id, piece in sorted(state.workpieces.items())
    }
    return {
        "at": format_time(moment) if moment is not None else None,
        "cranes": cranes,
        "workpieces": workpieces,
    }


def state_hash(state: ShopState, site: Site) -> str:
    """SHA-256 of the canonical state JSON: equal states, equal hashes, on any engine."""
    text = json.dumps(state_json(state, site), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def overlay_positions(state: ShopState, positions: Mapping[str, CranePosition]) -> ShopState:
    """The state with each crane at its latest telemetry position (principle 3).

    Telemetry adds the trajectory between events and changes no FSM state: a crane moves, and
    the workpiece it holds moves with it unless the crane is in Error (the coupling is
    suspended there). Returns a new state; ``state`` is not modified.
    """
    shown = state.copy()
    for crane_id, position in positions.items():
        crane = shown.crane(crane_id)
        shown.cranes[crane_id] = crane.at_position(position.x, position.y, position.z)
        if crane.status == "Holding" and crane.workpiece is not None:
            piece = shown.workpieces[crane.workpiece]
            shown.set_piece(crane.workpiece, piece.at_position(position.x, position.y, position.z))
        if shown.at is None or position.time > shown.at:
            shown.at = position.time
    return shown
