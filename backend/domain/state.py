"""The shop's state at one instant: cranes, workpieces and their couplings (the FSMs' states).

States are values: crane and workpiece states are frozen, and ``ShopState.copy`` is cheap, because
the projection keeps a snapshot every few thousand facts. Workpieces that have left the shop
(Terminated) never change again (Table 1), and after a year they are nearly all of them, so
every copy of a state shares one append-only log of them instead of copying it: a state sees
the first ``n`` entries, and a state that is not at the log's end (an old snapshot folded
forward for time travel) forks its own log before adding to it.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from datetime import datetime
from typing import Literal, TypeAlias

from backend.domain.site import Site

CraneStatus: TypeAlias = Literal["Idle", "Holding", "Error"]
WorkpieceStatus: TypeAlias = Literal["Placed", "Carried", "Terminated"]


def load_of(status: CraneStatus) -> bool | None:
    """Whether a crane in ``status`` holds a workpiece: None in Error, where nobody knows until
    an operator resolves it (the pipeline's reach-in rule asks, ``workers.loads``)."""
    return True if status == "Holding" else False if status == "Idle" else None


@dataclass(frozen=True, slots=True)
class CraneState:
    status: CraneStatus = "Idle"
    workpiece: str | None = None
    """The coupled workpiece (kept, suspended, while in Error)."""
    x: float | None = None
    y: float | None = None
    z: float | None = None
    since: datetime | None = None
    """When the crane entered its status."""
    error: str | None = None
    """Why the crane is in Error."""

    # Explicit copies instead of dataclasses.replace: the fold makes one per fact, and replace's
    # introspection was a fifth of the fold's time.
    def at_position(self, x: float, y: float, z: float) -> CraneState:
        return CraneState(self.status, self.workpiece, x, y, z, self.since, self.error)

    def entering(
        self,
        status: CraneStatus,
        since: datetime | None,
        workpiece: str | None,
        error: str | None = None,
    ) -> CraneState:
        """The crane in ``status`` from ``since``, coupled to ``workpiece``."""
        return CraneState(status, workpiece, self.x, self.y, self.z, since, error)


@dataclass(frozen=True, slots=True)
class WorkpieceState:
    status: WorkpieceStatus
    x: float
    y: float
    z: float
    since: datetime
    """When the workpiece entered its status (its residence start while Placed)."""
    crane: str | None = None

    def at_position(self, x: float, y: float, z: float) -> WorkpieceState:
        return WorkpieceState(self.status, x, y, z, self.since, self.crane)


class _TerminatedLog:
    """Terminated workpieces in the order they left; shared by states, appended at its end."""

    __slots__ = ("entries", "index")

    def __init__(self, entries: list[tuple[str, WorkpieceState]] | None = None) -> None:
        self.entries: list[tuple[str, WorkpieceState]] = entries or []
        self.index: dict[str, int] = {pid: i for i, (pid, _) in enumerate(self.entries)}


@dataclass(slots=True, eq=False)
class ShopState:
    """Cranes, workpieces and couplings at one instant; ``at`` is the last fact's time."""

    at: datetime | None = None
    cranes: dict[str, CraneState] = field(default_factory=dict)
    active: dict[str, WorkpieceState] = field(default_factory=dict)
    """Workpieces in the shop (Placed or Carried)."""
    placed: set[str] = field(default_factory=set)
    """Ids of Placed workpieces: the candidates of a grasp, kept to avoid scanning history."""
    _log: _TerminatedLog = field(default_factory=_TerminatedLog)
    _seen: int = 0
    """How many entries of the shared log belong to this state."""

    @classmethod
    def initial(cls, site: Site) -> ShopState:
        """Algorithm 1's initialisation: every crane of the site Idle, no workpiece."""
        return cls(cranes={crane_id: CraneState() for crane_id in site.crane_ids})

    def copy(self) -> ShopState:
        return ShopState(
            self.at, dict(self.cranes), dict(self.active), set(self.placed), self._log, self._seen
        )

    def crane(self, crane_id: str) -> CraneState:
        return self.cranes.get(crane_id) or CraneState()

    @property
    def workpieces(self) -> Mapping[str, WorkpieceState]:
        """Every workpiece ever registered, Terminated ones included (read-only)."""
        return _Workpieces(self)

    def piece(self, piece_id: str) -> WorkpieceState | None:
        piece = self.active.get(piece_id)
        if piece is not None:
            return piece
        index = self._log.index.get(piece_id)
        if index is not None and index < self._seen:
            return self._log.entries[index][1]
        return None

    def set_piece(self, piece_id: str, piece: WorkpieceState) -> None:
        if piece.status == "Placed":
            self.placed.add(piece_id)
        else:
            self.placed.discard(piece_id)
        if piece.status != "Terminated":
            self.active[piece_id] = piece
            return
        self.active.pop(piece_id, None)
        if self._seen != len(self._log.entries):
            self._log = _TerminatedLog(self._log.entries[: self._seen])
        self._log.index[piece_id] = len(self._log.entries)
        self._log.entries.append((piece_id, piece))
        self._seen += 1

    def terminated(self) -> Iterator[tuple[str, WorkpieceState]]:
        return iter(self._log.entries[: self._seen])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ShopState):
            return NotImplemented
        return (
            self.at == other.at
            and self.cranes == other.cranes
            and self.active == other.active
            and self.placed == other.placed
            and dict(self.terminated()) == dict(other.terminated())
        )

    def __repr__(self) -> str:
        return (
            f"ShopState(at={self.at!r}, cranes={self.cranes!r}, active={self.active!r}, "
            f"terminated={self._seen})"
        )


class _Workpieces(Mapping[str, WorkpieceState]):
    __slots__ = ("_state",)

    def __init__(self, state: ShopState) -> None:
        self._state = state

    def __getitem__(self, piece_id: str) -> WorkpieceState:
        piece = self._state.piece(piece_id)
        if piece is None:
            raise KeyError(piece_id)
        return piece

    def __contains__(self, piece_id: object) -> bool:
        return isinstance(piece_id, str) and self._state.piece(piece_id) is not None

    def __iter__(self) -> Iterator[str]:
        yield from self._state.active
        for piece_id, _ in self._state.terminated():
            yield piece_id

    def __len__(self) -> int:
        return len(self._state.active) + self._state._seen
