"""The event log, each workpiece's history and each crane's trajectory (issue 6, item 2).

    GET /api/events?type=&crane=&workpiece=&since=&until=&limit=&cursor=|after=
    GET /api/workpieces/{workpiece}/history?max_points=
    GET /api/cranes/{crane}/trajectory?since=&until=&max_points=

All need ``read``. Each log item is a recorded fact at its position with the events it derives
(on the log as it stands: a late fact can change what later ones derive, DESIGN.md principle 2).

Pages follow the log's positions, not time: an append lands after every existing position, so
paging with ``next`` from the first page to the one whose ``next`` is null returns each fact
matching the filters exactly once, however much was appended meanwhile. The cursor is opaque
(base64 of the last position looked at and a fingerprint of the filters: a cursor replayed with
other filters is refused, 422). A filtered page looks at no more than ``SCAN_BUDGET`` facts,
so a rare match in a long log gives short (even empty) pages with a ``next``, not a slow answer;
``after=N`` (a plain position) still starts a page after position N.
"""

# No ``from __future__ import annotations``: FastAPI reads the endpoints' annotations at run
# time.

import base64
import binascii
import hashlib
import json
from datetime import datetime, timedelta
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Path, Query, status
from fastapi.exceptions import RequestValidationError

from backend.api.history_schemas import (
    CarryView,
    CraneTrajectory,
    ResidenceView,
    TrajectoryPoint,
    WorkpieceHistory,
)
from backend.api.query_types import LAST_POSITION, EventType, Instant
from backend.api.roles import Permission, require
from backend.api.schemas import EventPage, LoggedFact, Problem, WorkpieceView
from backend.domain.events import (
    CranePosition,
    DerivedEvent,
    EntityId,
)
from backend.domain.history import EventFilter, downsample, subjects, workpiece_life
from backend.domain.projection import workpiece_json
from backend.domain.site import Site
from backend.domain.timestamps import format_time, normalize
from backend.projector import LiveProjector
from backend.store.base import EventStore, StoredFact

SCAN_CHUNK = 500
"""Facts read (and derived) at a time while a filtered page is filled."""
SCAN_BUDGET = 20_000
"""The most facts one filtered page looks at before it answers with what it found."""
DEFAULT_SPAN = timedelta(hours=1)
"""A trajectory without ``since`` covers this much before its end."""
_CURSOR_VERSION = 1

_NOT_FOUND: dict[int | str, dict[str, Any]] = {
    404: {"model": Problem, "description": "The site or the log has no such id."}
}
_INVALID: dict[int | str, dict[str, Any]] = {
    422: {"description": "A bad parameter: each `detail` entry's `loc` names it."}
}


def history_router(store: EventStore, projector: LiveProjector, site: Site) -> APIRouter:
    router = APIRouter(tags=["events"], dependencies=[Depends(require(Permission.READ))])

    @router.get(
        "/api/events",
        response_model=EventPage,
        responses={
            **_INVALID,
            404: {"model": Problem, "description": "The site has no such crane."},
        },
    )
    def events(
        type_: Annotated[
            list[EventType] | None,
            Query(
                alias="type",
                description="Recorded fact or derived event types (repeat for several); a fact "
                "matches if it is of one or derives one.",
            ),
        ] = None,
        crane: Annotated[EntityId | None, Query(description="Facts concerning this crane.")] = None,
        workpiece: Annotated[
            EntityId | None, Query(description="Facts concerning this workpiece.")
        ] = None,
        since: Annotated[Instant | None, Query(description="Floor time from (inclusive).")] = None,
        until: Annotated[Instant | None, Query(description="Floor time to (inclusive).")] = None,
        after: Annotated[
            int | None, Query(ge=0, le=LAST_POSITION, description="Start after this log position.")
        ] = None,
        cursor: Annotated[str | None, Query(description="The `next` of the previous page.")] = None,
        limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    ) -> EventPage:
        """The recorded facts in log order, each with the events it derives, filtered."""
        types = frozenset(type_ or ())  # EventType: an unknown one is refused with 422
        if crane is not None and crane not in site.crane_ids:
            raise HTTPException(
                status_code=status.HTTP_404_NOT_FOUND,
                detail=f"site {site.name!r} has no crane {crane!r}",
            )
        start, end = _time_range(since, until)
        wanted = EventFilter(types, crane, workpiece, start, end)
        fingerprint = _fingerprint(wanted)
        if cursor is not None and after is not None:
            raise _invalid("cursor", "give `cursor` or `after`, not both")
        position = _read_cursor(cursor, fingerprint) if cursor is not None else (after or 0)

        items: list[LoggedFact] = []
        scanned = 0
        while len(items) < limit and scanned < SCAN_BUDGET:
            # Unfiltered, every fact read is returned: read no more than the page holds.
            count = limit - len(items) if wanted.empty else SCAN_CHUNK
            entries = store.read_entries(position, count)
            if not entries:
                break
            derived = projector.derived_of(entries)
            for entry in entries:
                scanned += 1
                position = entry.position
                produced = derived.get(entry.position, [])
                if wanted.matches(entry.fact, produced):
                    items.append(_logged(entry, produced))
                    if len(items) == limit:
                        break
            if len(entries) < count:
                break
        head = store.head()
        return EventPage(
            events=items,
            next_after=position,
            next=_make_cursor(position, fingerprint) if position < head else None,
            head=head,
        )

    @router.get(
        "/api/workpieces/{workpiece}/history",
        response_model=WorkpieceHistory,
        tags=["state"],
        responses={**_NOT_FOUND, **_INVALID},
    )
    def workpiece_history(
        workpiece: Annotated[str, Path(description="A workpiece id, e.g. WP11.")],
        max_points: Annotated[
            int, Query(ge=2, le=10_000, description="Most trajectory points per carry.")
        ] = 500,
    ) -> WorkpieceHistory:
        """Every event concerning the workpiece, where it rested and for how long, and its
        trajectory while carried (the crane's telemetry between take-up and put-down)."""
        state, position = projector.folded()
        piece = state.piece(workpiece)
        registered = projector.registered_at(workpiece)
        if piece is None or registered is None:
            raise HTTPException(
                status_code=status.HTTP_404_NOT_FOUND,
                detail=f"no workpiece {workpiece!r} in the log (up to position {position})",
            )
        # It can be named by no fact after it was dispatched (Terminated never changes).
        end = piece.since if piece.status == "Terminated" else None
        window = projector.derive_window(registered, end, position)
        concerning = [
            (entry, derived)
            for entry, derived in window
            if workpiece in subjects(entry.fact, derived).workpieces
        ]
        life = workpiece_life(
            (event for _, derived in concerning for event in derived), workpiece, site
        )
        residences = [
            ResidenceView.model_validate(
                {
                    "region": r.region,
                    "x": r.x,
                    "y": r.y,
                    "from": format_time(r.start),
                    "to": None if r.end is None else format_time(r.end),
                    "duration_s": r.duration_s,
                    "began_by": r.began_by,
                    "ended_by": r.ended_by,
                }
            )
            for r in life.residences
        ]
        carries = []
        for carry in life.carries:
            points = store.read_positions(carry.crane, carry.start, carry.end)
            carries.append(
                CarryView.model_validate(
                    {
                        "crane": carry.crane,
                        "from": format_time(carry.start),
                        "to": None if carry.end is None else format_time(carry.end),
                        "duration_s": carry.duration_s,
                        "began_by": carry.began_by,
                        "ended_by": carry.ended_by,
                        "total_points": len(points),
                        "trajectory": [_point(p, site) for p in downsample(points, max_points)],
                    }
                )
            )
        current = workpiece_json(piece, site)
        return WorkpieceHistory(
            workpiece=workpiece,
            position=position,
            current=WorkpieceView.model_validate(current),
            events=[_logged(entry, derived) for entry, derived in concerning],
            residences=residences,
            carries=carries,
        )

    @router.get(
        "/api/cranes/{crane}/trajectory",
        response_model=CraneTrajectory,
        tags=["state"],
        responses={**_NOT_FOUND, **_INVALID},
    )
    def crane_trajectory(
        crane: Annotated[str, Path(description="A crane of the site, e.g. crane-1.")],
        since: Annotated[
            Instant | None,
            Query(description="From (inclusive); default: one hour before the end."),
        ] = None,
        until: Annotated[
            Instant | None,
            Query(description="To (inclusive); default: the newest position."),
        ] = None,
        max_points: Annotated[
            int, Query(ge=2, le=10_000, description="Most points returned (evenly spread).")
        ] = 1_000,
    ) -> CraneTrajectory:
        """The crane's telemetry in a time range: x, y, z, quality and region per point."""
        if crane not in site.crane_ids:
            raise HTTPException(
                status_code=status.HTTP_404_NOT_FOUND,
                detail=f"site {site.name!r} has no crane {crane!r}",
            )
        start, end = _time_range(since, until)
        if start is None:
            anchor = end
            if anchor is None:
                latest = store.latest_position(crane)
                anchor = None if latest is None else latest.time
            start = None if anchor is None else anchor - DEFAULT_SPAN
        points = store.read_positions(crane, start, end)
        return CraneTrajectory(
            crane=crane,
            since=None if start is None else format_time(start),
            until=None if end is None else format_time(end),
            total_points=len(points),
            points=[_point(p, site) for p in downsample(points, max_points)],
        )

    return router


def _logged(entry: StoredFact, derived: list[DerivedEvent]) -> LoggedFact:
    return LoggedFact(
        position=entry.position,
        event_id=entry.fact.event_id,
        fact=entry.fact.to_json(),
        derived=[event.to_json() for event in derived],
    )


def _point(position: CranePosition, site: Site) -> TrajectoryPoint:
    region = position.region
    if region is None:
        found = site.region_at(position.x, position.y)
        region = None if found is None else found.name
    return TrajectoryPoint(
        time=format_time(position.time),
        x=position.x,
        y=position.y,
        z=position.z,
        quality=position.quality,
        region=region,
    )


def _time_range(
    since: datetime | None, until: datetime | None
) -> tuple[datetime | None, datetime | None]:
    bounds: dict[str, datetime | None] = {"since": since, "until": until}
    for name, value in bounds.items():
        if value is not None:
            try:
                bounds[name] = normalize(value)
            except ValueError as exc:
                raise _invalid(name, str(exc)) from exc
    start, end = bounds["since"], bounds["until"]
    if start is not None and end is not None and end < start:
        raise _invalid(
            "until", f"{format_time(end)} is before since ({format_time(start)}): swap them"
        )
    return start, end


def _fingerprint(wanted: EventFilter) -> str:
    content: dict[str, Any] = {
        "types": sorted(wanted.types),
        "crane": wanted.crane,
        "workpiece": wanted.workpiece,
        "since": None if wanted.since is None else format_time(wanted.since),
        "until": None if wanted.until is None else format_time(wanted.until),
    }
    text = json.dumps(content, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _make_cursor(position: int, fingerprint: str) -> str:
    text = json.dumps({"v": _CURSOR_VERSION, "p": position, "f": fingerprint})
    return base64.urlsafe_b64encode(text.encode()).decode().rstrip("=")


def _read_cursor(cursor: str, fingerprint: str) -> int:
    try:
        padded = cursor + "=" * (-len(cursor) % 4)
        content = json.loads(base64.urlsafe_b64decode(padded.encode("ascii")))
        position = content["p"]
        version, issued_for = content["v"], content["f"]
    except (ValueError, KeyError, TypeError, UnicodeError, binascii.Error):
        raise _invalid("cursor", "not a cursor this API issued: pass a page's `next`") from None
    if version != _CURSOR_VERSION or not isinstance(position, int) or position < 0:
        raise _invalid("cursor", "not a cursor this API issued: pass a page's `next`")
    if issued_for != fingerprint:
        raise _invalid("cursor", "the cursor was issued for other filters: keep them the same")
    return position


def _invalid(field: str, message: str) -> RequestValidationError:
    return RequestValidationError(
        [{"loc": ["query", field], "msg": message, "type": "value_error"}]
    )
