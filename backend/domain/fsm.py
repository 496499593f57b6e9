"""The coupled finite state machines of the paper (Table 1, Algorithm 1), made exact.

Crane: ``Idle | Holding | Error``. Workpiece: ``Placed | Carried | Terminated``. A coupling
links a crane to the workpiece it holds. ``apply`` takes one recorded fact and the shop's state
and returns the derived events; the rules are DESIGN.md's "FSM semantics":

- grasp, crane Idle, a Placed workpiece within delta (nearest wins): ``Grasp``.
- grasp, crane Idle, nothing within delta: ``Fail`` (crane Error).
- release, crane Holding: ``Release``; the workpiece is Placed at the crane's coordinates
  (and, if that place is in an exit region, ``Outgoing``).
- none: ``None``; no change, also while in Error.
- any other grasp/release (grasp while Holding, release while Idle, either while Error):
  ``Fail``; crane Error. The coupling is suspended: a held workpiece stays Carried, frozen at
  its last valid coordinates, until a recovery.
- ``RecoverIdle``: Error -> Idle; a held workpiece is Placed at the given place (default: its
  last valid coordinates). ``RecoverHolding``: Error -> Holding the named workpiece.
- ``Incoming`` from a registration; ``Outgoing`` from a dispatch, a release in an exit region,
  or a carried workpiece taken beyond the floorplan.

There is no clock and no I/O: time comes from the facts. States are immutable values, so a
snapshot is a shallow copy of two dicts and a set. Facts that do not fit the state (a recovery
of a crane that is not in Error, a second registration of one id) are rejected by ``check``,
which the API calls before appending and the fold calls before applying.
"""

from __future__ import annotations

import math
from datetime import datetime

from backend.domain.events import (
    ActivityObserved,
    CraneFailed,
    CranePosition,
    CraneRecovered,
    DerivedEvent,
    DerivedType,
    Fact,
    WorkpieceDispatched,
    WorkpieceRegistered,
)
from backend.domain.site import Site
from backend.domain.state import CraneState, CraneStatus, ShopState, WorkpieceState

__all__ = ["CraneState", "Rejected", "ShopState", "WorkpieceState", "apply", "check"]


class Rejected(ValueError):
    """A fact that does not fit the state; the fold skips it, the API answers 409."""


def check(state: ShopState, fact: Fact) -> str | None:
    """Why ``fact`` cannot be applied to ``state``, or ``None`` if it can."""
    if isinstance(fact, WorkpieceRegistered):
        if state.piece(fact.workpiece) is not None:
            return f"workpiece {fact.workpiece} is already registered"
    elif isinstance(fact, WorkpieceDispatched):
        piece = state.piece(fact.workpiece)
        if piece is None:
            return f"workpiece {fact.workpiece} is not registered"
        if piece.status == "Terminated":
            return f"workpiece {fact.workpiece} has already left the shop"
    elif isinstance(fact, CraneFailed):
        if state.crane(fact.crane).status == "Error":
            return f"crane {fact.crane} is already in Error"
    elif isinstance(fact, CraneRecovered):
        return _check_recovery(state, fact)
    return None


def _check_recovery(state: ShopState, fact: CraneRecovered) -> str | None:
    crane = state.crane(fact.crane)
    if crane.status != "Error":
        return f"crane {fact.crane} is {crane.status}, not in Error: nothing to recover"
    if fact.to == "idle":
        return None
    assert fact.workpiece is not None  # enforced by CraneRecovered
    piece = state.piece(fact.workpiece)
    if piece is None:
        return f"workpiece {fact.workpiece} is not registered"
    if piece.status == "Terminated":
        return f"workpiece {fact.workpiece} has already left the shop"
    if piece.status == "Carried" and piece.crane != fact.crane:
        return f"workpiece {fact.workpiece} is carried by {piece.crane}"
    if crane.workpiece is not None and crane.workpiece != fact.workpiece:
        return (
            f"crane {fact.crane} still holds {crane.workpiece}: recover it to idle "
            f"(putting {crane.workpiece} down) before it can hold {fact.workpiece}"
        )
    return None


def apply(state: ShopState, fact: Fact, site: Site, derive: bool = True) -> list[DerivedEvent]:
    """Fold one fact into ``state`` (in place) and return the events it derives.

    With ``derive=False`` the state changes the same but no event objects are built: a rebuild
    that only needs the state is then twice as fast. Raises ``Rejected`` if ``check`` refuses
    the fact; ``state`` is then unchanged.
    """
    reason = check(state, fact)
    if reason is not None:
        raise Rejected(reason)
    if state.at is None or fact.time > state.at:
        state.at = fact.time
    specs = _transition(state, fact, site)
    return [_build(spec) for spec in specs] if derive else []


def _transition(state: ShopState, fact: Fact, site: Site) -> list[_Spec]:
    if isinstance(fact, ActivityObserved):
        return _observe_activity(state, fact, site)
    if isinstance(fact, CranePosition):
        return _move_crane(state, fact, site)
    if isinstance(fact, WorkpieceRegistered):
        return _register(state, fact)
    if isinstance(fact, WorkpieceDispatched):
        return _dispatch(state, fact.workpiece, fact.time, fact)
    if isinstance(fact, CraneFailed):
        crane = state.crane(fact.crane)
        reason_text = fact.reason or "failed by an operator"
        _set_crane(
            state, fact.crane, crane.entering("Error", fact.time, crane.workpiece, reason_text)
        )
        return [_event("Fail", fact, fact.crane, crane.workpiece, crane, reason_text)]
    return _recover(state, fact, site)


_Spec = tuple[
    DerivedType, Fact, str | None, str | None, "CraneState | WorkpieceState | None", str | None
]
"""A derived event not yet built: (type, fact, crane, workpiece, where, reason)."""


def _event(
    kind: DerivedType,
    fact: Fact,
    crane_id: str | None,
    workpiece_id: str | None,
    where: CraneState | WorkpieceState | None,
    reason: str | None = None,
) -> _Spec:
    return (kind, fact, crane_id, workpiece_id, where, reason)


def _build(spec: _Spec) -> DerivedEvent:
    kind, fact, crane_id, workpiece_id, where, reason = spec
    # Every field comes from validated facts and states: skip re-validation (a third of the
    # fold's time otherwise).
    return DerivedEvent.model_construct(
        type=kind,
        time=fact.time,
        crane=crane_id,
        workpiece=workpiece_id,
        x=where.x if where is not None else None,
        y=where.y if where is not None else None,
        z=where.z if where is not None else None,
        recorded=fact.recorded,
        reason=reason,
    )


def _set_crane(state: ShopState, crane_id: str, crane: CraneState) -> None:
    state.cranes[crane_id] = crane


def _set_piece(state: ShopState, piece_id: str, piece: WorkpieceState) -> None:
    state.set_piece(piece_id, piece)


def _observe_activity(state: ShopState, fact: ActivityObserved, site: Site) -> list[_Spec]:
    crane = state.crane(fact.crane).at_position(fact.x, fact.y, fact.z)
    _set_crane(state, fact.crane, crane)
    if fact.activity == "none":
        _carry(state, fact.crane, crane)
        return [_event("None", fact, fact.crane, crane.workpiece, crane)]
    if fact.activity == "grasp" and crane.status == "Idle":
        target = _nearest_placed(state, fact.x, fact.y, site.thresholds.delta_mm)
        if target is None:
            why = f"grasp with no workpiece within {site.thresholds.delta_mm:g} mm"
            return [_fail(state, fact, crane, why)]
        _set_crane(state, fact.crane, crane.entering("Holding", fact.time, target))
        _set_piece(
            state,
            target,
            WorkpieceState("Carried", fact.x, fact.y, fact.z, since=fact.time, crane=fact.crane),
        )
        return [_event("Grasp", fact, fact.crane, target, crane)]
    if fact.activity == "release" and crane.status == "Holding":
        assert crane.workpiece is not None
        held = crane.workpiece
        _set_crane(state, fact.crane, crane.entering("Idle", fact.time, None))
        placed = WorkpieceState("Placed", fact.x, fact.y, fact.z, since=fact.time)
        _set_piece(state, held, placed)
        events = [_event("Release", fact, fact.crane, held, crane)]
        if _in_exit(site, fact.x, fact.y):
            events.extend(_dispatch(state, held, fact.time, fact))
        return events
    why = f"{fact.activity} while {crane.status}"
    return [_fail(state, fact, crane, why)]


def _fail(state: ShopState, fact: ActivityObserved, crane: CraneState, why: str) -> _Spec:
    # The held workpiece is not moved to the failing observation: it freezes where it last was
    # validly carried.
    if crane.status != "Error":
        _set_crane(state, fact.crane, crane.entering("Error", fact.time, crane.workpiece, why))
    return _event("Fail", fact, fact.crane, crane.workpiece, crane, why)


def _nearest_placed(state: ShopState, x: float, y: float, delta_mm: float) -> str | None:
    """The Placed workpiece nearest to (x, y) in the floor plane within delta; ties by id."""
    best: tuple[float, str] | None = None
    for piece_id in state.placed:
        piece = state.active[piece_id]
        distance = math.hypot(piece.x - x, piece.y - y)
        if distance <= delta_mm and (best is None or (distance, piece_id) < best):
            best = (distance, piece_id)
    return None if best is None else best[1]


def _carry(state: ShopState, crane_id: str, crane: CraneState) -> None:
    """While Holding (not in Error), the coupled workpiece's coordinates follow the crane's."""
    if crane.status != "Holding" or crane.workpiece is None or crane.x is None:
        return
    assert crane.y is not None
    assert crane.z is not None
    piece = state.active[crane.workpiece]
    state.set_piece(crane.workpiece, piece.at_position(crane.x, crane.y, crane.z))


def _move_crane(state: ShopState, fact: CranePosition, site: Site) -> list[_Spec]:
    crane = state.crane(fact.crane).at_position(fact.x, fact.y, fact.z)
    _set_crane(state, fact.crane, crane)
    _carry(state, fact.crane, crane)
    plan = site.floorplan
    outside = not (0 <= fact.x <= plan.width_mm and 0 <= fact.y <= plan.depth_mm)
    if outside and crane.status == "Holding" and crane.workpiece is not None:
        return _dispatch(state, crane.workpiece, fact.time, fact)
    return []


def _in_exit(site: Site, x: float, y: float) -> bool:
    region = site.region_at(x, y)
    return region is not None and region.kind == "exit"


def _register(state: ShopState, fact: WorkpieceRegistered) -> list[_Spec]:
    piece = WorkpieceState("Placed", fact.x, fact.y, fact.z or 0.0, since=fact.time)
    _set_piece(state, fact.workpiece, piece)
    return [_event("Incoming", fact, None, fact.workpiece, piece)]


def _dispatch(state: ShopState, piece_id: str, time: datetime, fact: Fact) -> list[_Spec]:
    """``Outgoing``: the workpiece is Terminated and its crane, if any, lets go of it."""
    piece = state.active[piece_id]
    if piece.crane is not None:
        crane = state.crane(piece.crane)
        if crane.workpiece == piece_id:
            status: CraneStatus = "Idle" if crane.status == "Holding" else crane.status
            since = time if status != crane.status else crane.since
            _set_crane(state, piece.crane, crane.entering(status, since, None, crane.error))
    terminated = WorkpieceState("Terminated", piece.x, piece.y, piece.z, since=time)
    _set_piece(state, piece_id, terminated)
    return [_event("Outgoing", fact, piece.crane, piece_id, terminated)]


def _recover(state: ShopState, fact: CraneRecovered, site: Site) -> list[_Spec]:
    crane = state.crane(fact.crane)
    if fact.to == "idle":
        _set_crane(
            state,
            fact.crane,
            crane.entering("Idle", fact.time, None),
        )
        if crane.workpiece is None:
            return [_event("RecoverIdle", fact, fact.crane, None, crane, fact.reason)]
        held = state.active[crane.workpiece]
        x = fact.x if fact.x is not None else held.x
        y = fact.y if fact.y is not None else held.y
        placed = WorkpieceState("Placed", x, y, held.z, since=fact.time)
        _set_piece(state, crane.workpiece, placed)
        events = [_event("RecoverIdle", fact, fact.crane, crane.workpiece, placed, fact.reason)]
        if _in_exit(site, x, y):
            events.extend(_dispatch(state, crane.workpiece, fact.time, fact))
        return events
    assert fact.workpiece is not None
    piece = state.active[fact.workpiece]
    holding = crane.entering("Holding", fact.time, fact.workpiece)
    _set_crane(state, fact.crane, holding)
    x = crane.x if crane.x is not None else piece.x
    y = crane.y if crane.y is not None else piece.y
    z = crane.z if crane.z is not None else piece.z
    since = piece.since if piece.status == "Carried" else fact.time
    carried = WorkpieceState("Carried", x, y, z, since=since, crane=fact.crane)
    _set_piece(state, fact.workpiece, carried)
    return [_event("RecoverHolding", fact, fact.crane, fact.workpiece, carried, fact.reason)]
