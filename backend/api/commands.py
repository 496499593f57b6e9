"""Operators' commands, each recorded as a fact, and recovery suggestions for a crane in Error.

    POST /api/commands/register   {workpiece, x, y, z?, reason, based_on}   -> 201 Incoming
    POST /api/commands/dispatch   {workpiece, reason, based_on}              -> 201 Outgoing
    POST /api/commands/fail       {crane, reason, based_on}                  -> 201 Fail
    POST /api/commands/recover    {crane, to: idle, x?, y?, reason, based_on}
                                  {crane, to: holding, workpiece, reason, based_on}
    GET  /api/cranes/{crane}/suggestions                                     -> ranked recovers

Commands need the ``command`` permission (operator and above, signed in; a cookie request also
its CSRF token); suggestions need ``read``. The fact is recorded with ``by`` = the operator's
username, their ``reason``, and ``time`` = the server's clock, never before the last fact the
state holds (so the fold puts it after everything the operator saw).

A command is decided on the state at the log's head and appended with that head as the store's
``expected_position`` (optimistic concurrency, atomic in both adapters: SQLite's write lock,
PostgreSQL's table lock, so it holds across processes too). Each attempt:

1. fold the log up to its head (the live projector catches up in this thread);
2. 409 ``stale`` if a fact after ``based_on`` changed a subject of the command
   (``backend.domain.commands`` states the rule), with those facts and their derived events;
3. 409 ``refused`` if ``fsm.check`` refuses the fact on that state, with its reason;
4. append expecting that head. If anything was appended meanwhile the store refuses, and the
   attempt starts over on the new head: of two operators recovering one crane at once, the
   second finds the first's recovery at step 2 and gets 409.

The log moving for unrelated reasons (perception appends) only costs another attempt; after
``MAX_ATTEMPTS`` the answer is 503 with Retry-After, which a client retries as is.
"""

# No ``from __future__ import annotations``: FastAPI reads the endpoints' annotations at run
# time, and the request bodies are resolved from them.

import logging
import uuid
from collections.abc import Callable
from datetime import datetime, timedelta
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Path, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from backend.api.command_schemas import (
    Change,
    CommandConflict,
    CommandRecorded,
    DispatchCommand,
    FailCommand,
    RecoverCommand,
    RecoverHoldingCommand,
    RecoverIdleCommand,
    RegisterCommand,
    Suggestions,
    SuggestionView,
)
from backend.api.roles import Permission, Principal, require
from backend.api.schemas import Problem
from backend.domain.commands import CommandFact, changes, subjects_of
from backend.domain.events import (
    CraneFailed,
    CraneRecovered,
    WorkpieceDispatched,
    WorkpieceRegistered,
)
from backend.domain.fsm import apply, check
from backend.domain.site import Site
from backend.domain.suggestions import suggest
from backend.domain.timestamps import normalize
from backend.metrics import Metrics
from backend.projector import LiveProjector
from backend.store.base import EventStore
from backend.store.errors import ConcurrencyConflict

log = logging.getLogger(__name__)

Clock = Callable[[], datetime]
MAX_ATTEMPTS = 20
"""Appends that may find the head moved before a command gives up with 503."""
RETRY_AFTER_S = 1
TELEMETRY_SPAN = timedelta(minutes=30)
"""How much of a crane's telemetry before its Fail the suggestions look at."""

_ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"model": Problem, "description": "Not signed in."},
    403: {"model": Problem, "description": "Not an operator, or a cookie without its CSRF token."},
    409: {
        "model": CommandConflict,
        "description": "The state changed since `based_on` (or `based_on` is beyond the "
        "log's head), or the FSM refuses the command on the current state.",
    },
    404: {"model": Problem, "description": "The site has no such crane."},
    422: {"description": "An invalid command: each `detail` entry's `loc` names the field."},
    503: {"model": Problem, "description": "The store is unreachable or the log too busy: retry."},
}


Operator = Annotated[Principal, Depends(require(Permission.COMMAND))]
"""The operator (or manager, admin) sending the command, signed in with the CSRF token."""


class _Busy(Exception):
    """Every attempt found the head moved: the log is too busy right now."""


def commands_router(
    store: EventStore,
    projector: LiveProjector,
    site: Site,
    clock: Clock,
    metrics: Metrics | None = None,
) -> APIRouter:
    router = APIRouter(tags=["commands"])
    readers = [Depends(require(Permission.READ))]

    def record(
        build: Callable[[datetime], CommandFact], based_on: int
    ) -> CommandRecorded | JSONResponse:
        try:
            return _record(build, based_on)
        except _Busy:
            raise HTTPException(
                status_code=status.HTTP_503_SERVICE_UNAVAILABLE,
                detail=(
                    f"the log moved on {MAX_ATTEMPTS} times while this command was checked: "
                    "send it again"
                ),
                headers={"Retry-After": str(RETRY_AFTER_S)},
            ) from None

    def _record(
        build: Callable[[datetime], CommandFact], based_on: int
    ) -> CommandRecorded | JSONResponse:
        for _ in range(MAX_ATTEMPTS):
            projector.catch_up()
            state, position = projector.folded()
            if based_on > position:  # a state this server has not reached: decide again
                return _conflict(
                    CommandConflict(
                        detail=f"based_on: position {based_on} is beyond the log's head "
                        f"({position}): take it from GET /api/state",
                        conflict="stale",
                        position=position,
                    )
                )
            now = normalize(clock())
            fact = build(now if state.at is None or now >= state.at else state.at)
            subjects = subjects_of(fact)
            stale = []
            for entry, derived in projector.derived_since(based_on, position):
                touching = changes(derived, subjects)
                if touching:
                    stale.append(
                        Change(
                            position=entry.position,
                            fact=entry.fact.to_json(),
                            derived=[event.to_json() for event in touching],
                        )
                    )
            if stale:
                return _conflict(
                    CommandConflict(
                        detail=(
                            f"{len(stale)} fact(s) appended since position {based_on} changed "
                            "what this command relies on: decide again on the current state"
                        ),
                        conflict="stale",
                        position=position,
                        changes=stale,
                    )
                )
            why = check(state, fact)
            if why is not None:
                return _conflict(CommandConflict(detail=why, conflict="refused", position=position))
            try:
                appended = store.append([fact], expected_position=position)
            except ConcurrencyConflict:
                continue  # someone appended after the state we checked: check again
            stored = store.read_entries(appended.positions[0] - 1, 1)[0]
            if metrics is not None:
                metrics.appended([stored.fact])
            derived = apply(state, stored.fact, site)
            log.info(
                "command %s by %s at position %d: %s",
                stored.fact.type,
                getattr(stored.fact, "by", None),
                stored.position,
                getattr(stored.fact, "reason", None),
            )
            return CommandRecorded(
                position=stored.position,
                fact=stored.fact.to_json(),
                derived=[event.to_json() for event in derived],
            )
        raise _Busy

    def known_crane(crane: str) -> None:
        if crane not in site.crane_ids:
            raise HTTPException(
                status_code=status.HTTP_404_NOT_FOUND,
                detail=f"site {site.name!r} has no crane {crane!r}",
            )

    def on_floor(x: float, y: float) -> None:
        plan = site.floorplan
        if not 0 <= x <= plan.width_mm:
            raise _invalid("x", f"{x:g} mm is off the floorplan (0..{plan.width_mm:g} mm)")
        if not 0 <= y <= plan.depth_mm:
            raise _invalid("y", f"{y:g} mm is off the floorplan (0..{plan.depth_mm:g} mm)")

    created: dict[str, Any] = {
        "status_code": status.HTTP_201_CREATED,
        "response_model": CommandRecorded,
        "responses": _ERRORS,
    }

    @router.post("/api/commands/register", **created)
    def register(body: RegisterCommand, operator: Operator) -> CommandRecorded | JSONResponse:
        """Register a workpiece entering the shop where it lies (``Incoming``)."""
        on_floor(body.x, body.y)
        return record(
            lambda time: WorkpieceRegistered(
                id=_new_id(),
                time=time,
                workpiece=body.workpiece,
                x=body.x,
                y=body.y,
                z=body.z,
                by=operator.name,
                reason=body.reason,
            ),
            body.based_on,
        )

    @router.post("/api/commands/dispatch", **created)
    def dispatch(body: DispatchCommand, operator: Operator) -> CommandRecorded | JSONResponse:
        """Dispatch a workpiece out of the shop (``Outgoing``)."""
        return record(
            lambda time: WorkpieceDispatched(
                id=_new_id(),
                time=time,
                workpiece=body.workpiece,
                by=operator.name,
                reason=body.reason,
            ),
            body.based_on,
        )

    @router.post("/api/commands/fail", **created)
    def fail(body: FailCommand, operator: Operator) -> CommandRecorded | JSONResponse:
        """Put a crane into Error by hand (``Fail``), e.g. when its handling looks wrong."""
        known_crane(body.crane)
        return record(
            lambda time: CraneFailed(
                id=_new_id(), time=time, crane=body.crane, by=operator.name, reason=body.reason
            ),
            body.based_on,
        )

    @router.post("/api/commands/recover", **created)
    def recover(body: RecoverCommand, operator: Operator) -> CommandRecorded | JSONResponse:
        """Recover a crane in Error: to Idle (putting a held workpiece down at x, y, or where it
        last was), or to Holding a named workpiece (``RecoverIdle`` / ``RecoverHolding``)."""
        known_crane(body.crane)
        workpiece: str | None = None
        x: float | None = None
        y: float | None = None
        if isinstance(body, RecoverIdleCommand):
            if (body.x is None) != (body.y is None):
                missing = "y" if body.y is None else "x"
                raise _invalid(missing, "give both x and y of the put-down place, or neither")
            if body.x is not None and body.y is not None:
                on_floor(body.x, body.y)
            x, y = body.x, body.y
        else:
            workpiece = body.workpiece
        return record(
            lambda time: CraneRecovered(
                id=_new_id(),
                time=time,
                crane=body.crane,
                to=body.to,
                workpiece=workpiece,
                x=x,
                y=y,
                by=operator.name,
                reason=body.reason,
            ),
            body.based_on,
        )

    @router.get(
        "/api/cranes/{crane}/suggestions",
        response_model=Suggestions,
        tags=["state"],
        dependencies=readers,
        responses={404: {"model": Problem, "description": "The site has no such crane."}},
    )
    def suggestions(
        crane: Annotated[str, Path(description="A crane of the site, e.g. crane-1.")],
    ) -> Suggestions:
        """Ranked corrections for a crane in Error, each a ready ``/recover`` body, with the
        evidence behind it; an empty list for a crane that is not in Error."""
        if crane not in site.crane_ids:
            raise HTTPException(
                status_code=status.HTTP_404_NOT_FOUND,
                detail=f"site {site.name!r} has no crane {crane!r}",
            )
        state, position = projector.folded()
        current = state.crane(crane)
        found = []
        if current.status == "Error" and current.since is not None:
            # The facts since the held workpiece was taken up (or the Fail): what the
            # hypotheses look at.
            start = current.since
            held = state.piece(current.workpiece) if current.workpiece is not None else None
            if held is not None and held.since < start:
                start = held.since
            facts = [e.fact for e in store.iter_between(start, None) if e.position <= position]
            # Telemetry is dense (about 1 Hz): the last stops before the Fail are enough.
            positions = store.read_positions(
                crane, max(start, current.since - TELEMETRY_SPAN), None
            )
            found = suggest(state, facts, crane, site.thresholds, positions, site)
        views = []
        for rank, suggestion in enumerate(found, start=1):
            recovery = suggestion.recovery
            reason = f"accepted suggestion {rank}: {suggestion.summary}"[:500]
            body: RecoverIdleCommand | RecoverHoldingCommand
            if recovery.to == "holding":
                assert recovery.workpiece is not None
                body = RecoverHoldingCommand(
                    crane=crane,
                    to="holding",
                    workpiece=recovery.workpiece,
                    reason=reason,
                    based_on=position,
                )
            else:
                body = RecoverIdleCommand(
                    crane=crane,
                    to="idle",
                    x=recovery.x,
                    y=recovery.y,
                    reason=reason,
                    based_on=position,
                )
            views.append(
                SuggestionView(
                    rank=rank,
                    hypothesis=suggestion.hypothesis,
                    summary=suggestion.summary,
                    score=suggestion.score,
                    evidence=list(suggestion.evidence),
                    distance_mm=suggestion.distance_mm,
                    confidence=suggestion.confidence,
                    recover=body,
                )
            )
        return Suggestions(
            crane=crane,
            state=current.status,
            error=current.error,
            position=position,
            suggestions=views,
        )

    return router


def _new_id() -> str:
    # A fresh id per command: two operators' identical commands are two decisions, and the
    # content-derived id would merge them within one millisecond.
    return str(uuid.uuid4())


def _conflict(conflict: CommandConflict) -> JSONResponse:
    return JSONResponse(status_code=status.HTTP_409_CONFLICT, content=conflict.model_dump())


def _invalid(field: str, message: str) -> RequestValidationError:
    return RequestValidationError([{"loc": ["body", field], "msg": message, "type": "value_error"}])
