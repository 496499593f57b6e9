"""Analytics over a time window: the residence Gantt and crane utilization (issue 6, item 6).

    GET /api/analytics/residences?since=&until=                          -> Residences
    GET /api/analytics/utilization?since=&until=&by=&shifts=&tz=         -> Utilization

Both need the ``read`` permission. ``until`` defaults to now and is never later than now (an
open residence or a running shift is measured "so far", not into the future); ``since``
defaults to 24 hours before ``until``; a window is at most ``MAX_WINDOW`` long. Days and shifts
are cut on the local clock of ``tz`` (an IANA name, default UTC); ``shifts`` lists the shift
starts (``06:00,14:00,22:00``, optionally named: ``early=06:00,...``; that pattern by default).

The window is computed from the projection: the state at ``since`` (time travel: the nearest
snapshot plus its tail), then every fact up to ``until`` folded by ``backend.domain.analytics``,
whose docstring defines each quantity; telemetry adds the cranes' empty runs. Only facts the
live projection has folded are used, so the answer agrees with ``GET /api/state``.
"""

from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Annotated, Any, Literal
from zoneinfo import ZoneInfo

from fastapi import APIRouter, Depends, Query
from fastapi.exceptions import RequestValidationError

from backend.api.analytics_schemas import (
    CraneUsage,
    PeriodUsage,
    RegionView,
    Residences,
    ResidenceView,
    ShiftView,
    TransitView,
    Utilization,
)
from backend.api.query_types import Instant
from backend.api.roles import Permission, require
from backend.api.schemas import Problem
from backend.domain.analytics import (
    DEFAULT_MAX_GAP_S,
    DEFAULT_MOVING_MM_S,
    CraneUtilization,
    Timeline,
    timeline,
    utilization,
)
from backend.domain.periods import (
    DEFAULT_SHIFTS,
    PeriodError,
    PeriodKind,
    ShiftPattern,
    parse_shifts,
    parse_zone,
    periods,
)
from backend.domain.site import Site
from backend.domain.timestamps import normalize
from backend.projector import LiveProjector
from backend.reports.exports import ResidenceReport, UtilizationReport
from backend.store.base import EventStore

Clock = Callable[[], datetime]
MAX_WINDOW = timedelta(days=92)
"""A quarter: the longest range one report folds (and reads the telemetry of)."""
DEFAULT_WINDOW = timedelta(hours=24)

ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"model": Problem, "description": "Not signed in."},
    403: {"model": Problem, "description": "Not allowed to see this."},
    422: {"description": "An invalid parameter: each `detail` entry's `loc` names it."},
    503: {"model": Problem, "description": "The store is unreachable: retry."},
}

Since = Annotated[
    Instant | None,
    Query(description="Window start, ISO 8601 with offset; default: 24 h before `until`."),
]
Until = Annotated[
    Instant | None,
    Query(description="Window end, ISO 8601 with offset; default and latest: now."),
]
By = Annotated[
    Literal["shift", "day", "range"],
    Query(description="Periods: each shift, each local day, or the whole range."),
]
Shifts = Annotated[
    str | None,
    Query(
        max_length=400,
        description=(
            "Shift starts on the local clock, e.g. `06:00,14:00,22:00` or "
            "`early=06:00,late=14:00,night=22:00`; default: the site's `shifts` (unset: "
            f"`{DEFAULT_SHIFTS}`)."
        ),
    ),
]
Zone = Annotated[
    str | None,
    Query(
        max_length=64,
        description=(
            "IANA time zone days and shifts are cut in, e.g. Asia/Seoul; default: the site's "
            "`time_zone`."
        ),
    ),
]


@dataclass(frozen=True, slots=True)
class Window:
    since: datetime
    until: datetime


@dataclass(frozen=True, slots=True)
class UtilizationQuery:
    window: Window
    by: PeriodKind
    zone: ZoneInfo
    pattern: ShiftPattern | None


def invalid(field: str, message: str) -> RequestValidationError:
    return RequestValidationError(
        [{"loc": ["query", field], "msg": message, "type": "value_error"}]
    )


def window_of(since: datetime | None, until: datetime | None, now: datetime) -> Window:
    """The window asked for, defaults filled in, ``until`` clamped to ``now``."""
    try:
        end = min(normalize(until), now) if until is not None else now
    except ValueError as exc:
        raise invalid("until", str(exc)) from exc
    try:
        start = normalize(since) if since is not None else end - DEFAULT_WINDOW
    except ValueError as exc:
        raise invalid("since", str(exc)) from exc
    if start >= end:
        raise invalid("since", "must be before 'until' (and before now)")
    if end - start > MAX_WINDOW:
        raise invalid("since", f"a window is at most {MAX_WINDOW.days} days long")
    return Window(start, end)


def zone_of(name: str | None, site: Site) -> ZoneInfo:
    """The zone ``tz`` names, or the site's own when it names none."""
    try:
        return parse_zone(site.time_zone if name is None else name)
    except PeriodError as exc:
        raise invalid("tz", str(exc)) from exc


class Analyst:
    """Reads a window's facts and telemetry and computes the reports; shared with exports."""

    def __init__(
        self, store: EventStore, projector: LiveProjector, site: Site, clock: Clock
    ) -> None:
        self.store, self.projector, self.site, self.clock = store, projector, site, clock

    def utilization_query(
        self,
        since: Since = None,
        until: Until = None,
        by: By = "range",
        shifts: Shifts = None,
        tz: Zone = None,
    ) -> UtilizationQuery:
        """A dependency: the query parameters of a utilization report, checked."""
        window = window_of(since, until, normalize(self.clock()))
        zone = zone_of(tz, self.site)
        pattern = None
        if by == "shift" or shifts is not None:
            try:
                pattern = parse_shifts(shifts if shifts is not None else self.site.shifts, zone)
            except PeriodError as exc:
                raise invalid("shifts", str(exc)) from exc
        return UtilizationQuery(window, by, zone, pattern)

    def window_query(self, since: Since = None, until: Until = None) -> Window:
        """A dependency: the window of a residence report, checked."""
        return window_of(since, until, normalize(self.clock()))

    def timeline(self, window: Window) -> Timeline:
        position = self.projector.position  # read first: facts after it are not folded yet
        start = self.projector.state_at(window.since)
        tail = (
            entry.fact
            for entry in self.store.iter_between(window.since, window.until)
            # state_at folded every fact at or before since already
            if entry.fact.time > window.since and entry.position <= position
        )
        return timeline(tail, self.site, window.until, initial=start)

    def residence_report(self, window: Window, zone: ZoneInfo) -> ResidenceReport:
        line = self.timeline(window)
        return ResidenceReport(
            site=self.site.name,
            since=window.since,
            until=window.until,
            zone=zone,
            regions=[(region.name, region.kind) for region in self.site.regions],
            residences=line.residences_between(window.since, window.until),
            transits=line.transits_between(window.since, window.until),
        )

    def utilization_report(self, query: UtilizationQuery) -> UtilizationReport:
        window = query.window
        line = self.timeline(window)
        cranes = self.site.crane_ids
        # A little telemetry before the window: the move that crosses its start counts.
        margin = timedelta(seconds=DEFAULT_MAX_GAP_S)
        positions = {
            crane: self.store.read_positions(crane, window.since - margin, window.until)
            for crane in cranes
        }
        try:
            cut = periods(window.since, window.until, query.by, query.zone, query.pattern)
            whole = periods(window.since, window.until, "range")
        except PeriodError as exc:
            raise invalid("by", str(exc)) from exc
        return UtilizationReport(
            site=self.site.name,
            since=window.since,
            until=window.until,
            zone=query.zone,
            by=query.by,
            crane_names={crane.id: crane.name for crane in self.site.cranes},
            rows=utilization(line, cut, cranes, positions),
            totals=utilization(line, whole, cranes, positions),
        )


def analytics_router(
    store: EventStore, projector: LiveProjector, site: Site, clock: Clock
) -> APIRouter:
    analyst = Analyst(store, projector, site, clock)
    router = APIRouter(
        tags=["analytics"], dependencies=[Depends(require(Permission.READ))], responses=ERRORS
    )

    @router.get("/api/analytics/residences", response_model=Residences)
    def residences(window: Annotated[Window, Depends(analyst.window_query)]) -> Residences:
        """Where each workpiece rested, in which region and for how long (the Gantt of the
        paper's Fig. 12), and its transits between residences, over [since, until]."""
        report = analyst.residence_report(window, ZoneInfo("UTC"))
        return residences_view(report)

    @router.get("/api/analytics/utilization", response_model=Utilization)
    def crane_utilization(
        query: Annotated[UtilizationQuery, Depends(analyst.utilization_query)],
    ) -> Utilization:
        """Each crane's handling operations and time holding, moving empty, idle and in
        Error, per shift, local day or the whole range (the paper's "Crane 1: 300
        operations, 2.75 h active")."""
        return utilization_view(analyst.utilization_report(query), query)

    return router


def residences_view(report: ResidenceReport) -> Residences:
    since, until = report.since, report.until
    return Residences(
        site=report.site,
        since=since,
        until=until,
        regions=[RegionView(name=name, kind=kind) for name, kind in report.regions],
        workpieces=report.workpieces(),
        residences=[
            ResidenceView(
                workpiece=r.workpiece,
                region=r.region,
                region_kind=r.region_kind,
                x=r.x_mm,
                y=r.y_mm,
                start=r.start,
                end=r.end,
                resting=r.end is None,
                duration_s=r.duration_s(until),
                in_range_s=r.within_s(since, until),
                ended_by=r.ended_by,
            )
            for r in report.residences
        ],
        transits=[
            TransitView(
                workpiece=t.workpiece,
                crane=t.crane,
                from_region=t.from_region,
                to_region=t.to_region,
                start=t.start,
                end=t.end,
                carried=t.end is None,
                duration_s=t.duration_s(until),
            )
            for t in report.transits
        ],
    )


def _usage(u: CraneUtilization, names: dict[str, str]) -> CraneUsage:
    return CraneUsage(
        crane=u.crane,
        name=names.get(u.crane, u.crane),
        operations=u.operations,
        grasps=u.grasps,
        releases=u.releases,
        recoveries=u.recoveries,
        fails=u.fails,
        holding_s=u.holding_s,
        moving_empty_s=u.moving_empty_s,
        busy_s=u.busy_s,
        idle_s=u.idle_s,
        error_s=u.error_s,
        utilization=u.utilization,
        telemetry_samples=u.telemetry_samples,
    )


def utilization_view(report: UtilizationReport, query: UtilizationQuery) -> Utilization:
    names = report.crane_names
    grouped: dict[tuple[datetime, str], list[CraneUtilization]] = {}
    for row in report.rows:
        grouped.setdefault((row.period.start, row.period.label), []).append(row)
    period_views = []
    for rows in grouped.values():
        period = rows[0].period
        period_views.append(
            PeriodUsage(
                label=period.label,
                kind=period.kind,
                shift=period.shift,
                start=period.start,
                end=period.end,
                length_s=period.length_s,
                cranes=[_usage(row, names) for row in rows],
            )
        )
    shifts = None
    if query.pattern is not None:
        shifts = [
            ShiftView(name=shift.name, start=f"{shift.start:%H:%M}")
            for shift in query.pattern.shifts
        ]
    return Utilization(
        site=report.site,
        since=report.since,
        until=report.until,
        by=query.by,
        tz=query.zone.key,
        shifts=shifts,
        moving_mm_s=DEFAULT_MOVING_MM_S,
        max_gap_s=DEFAULT_MAX_GAP_S,
        totals=[_usage(u, names) for u in report.totals],
        periods=period_views,
    )
