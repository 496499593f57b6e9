"""Downloadable reports for managers (issue 6, item 7): utilization and residences.

    GET /api/exports/utilization.{csv,xlsx,pdf}?since=&until=&by=&shifts=&tz=
    GET /api/exports/residences.{csv,xlsx,pdf}?since=&until=&tz=

The ``export`` permission: managers and admins signed in, or an API token with the ``export``
scope (a scheduled script). Same windows and parameters as ``backend.api.analytics``; the
formats are ``backend.reports.exports``'. Each answer is an attachment named after the report
and its range, e.g. ``forgetrace-utilization-20241001T0600Z-20241002T0600Z.xlsx``. Nothing of
the site's cameras goes into a report.
"""

from collections.abc import Callable
from datetime import datetime
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Response

from backend.api.analytics import ERRORS, Analyst, Clock, UtilizationQuery, Window, Zone, zone_of
from backend.api.roles import Permission, require
from backend.domain.site import Site
from backend.projector import LiveProjector
from backend.reports import exports
from backend.reports.exports import ResidenceReport, UtilizationReport
from backend.store.base import EventStore

MEDIA_TYPES = {
    "csv": "text/csv; charset=utf-8",
    "xlsx": "application/vnd.openxmlformats-officedocument.spreadsheetml.sheet",
    "pdf": "application/pdf",
}
UTILIZATION_WRITERS: dict[str, Callable[[UtilizationReport], bytes]] = {
    "csv": exports.utilization_csv,
    "xlsx": exports.utilization_xlsx,
    "pdf": exports.utilization_pdf,
}
RESIDENCE_WRITERS: dict[str, Callable[[ResidenceReport], bytes]] = {
    "csv": exports.residences_csv,
    "xlsx": exports.residences_xlsx,
    "pdf": exports.residences_pdf,
}


def attachment(content: bytes, report: str, fmt: str, since: datetime, until: datetime) -> Response:
    name = f"forgetrace-{report}-{_stamp(since)}-{_stamp(until)}.{fmt}"
    return Response(
        content=content,
        media_type=MEDIA_TYPES[fmt],
        headers={
            "Content-Disposition": f'attachment; filename="{name}"',
            # A report is a snapshot of the log at one instant: nobody between should keep it.
            "Cache-Control": "no-store",
        },
    )


def _stamp(moment: datetime) -> str:
    return moment.strftime("%Y%m%dT%H%MZ")


def exports_router(
    store: EventStore, projector: LiveProjector, site: Site, clock: Clock
) -> APIRouter:
    analyst = Analyst(store, projector, site, clock)
    router = APIRouter(
        tags=["exports"], dependencies=[Depends(require(Permission.EXPORT))], responses=ERRORS
    )
    for fmt in MEDIA_TYPES:
        router.add_api_route(
            f"/api/exports/utilization.{fmt}",
            _utilization_route(analyst, fmt),
            methods=["GET"],
            name=f"export-utilization-{fmt}",
            summary=f"Crane utilization as {fmt.upper()}",
            response_class=Response,
            responses=_file_response(fmt),
        )
        router.add_api_route(
            f"/api/exports/residences.{fmt}",
            _residences_route(analyst, fmt),
            methods=["GET"],
            name=f"export-residences-{fmt}",
            summary=f"Workpiece residences as {fmt.upper()}",
            response_class=Response,
            responses=_file_response(fmt),
        )
    return router


def _file_response(fmt: str) -> dict[int | str, dict[str, Any]]:
    return {200: {"content": {MEDIA_TYPES[fmt].split(";")[0]: {}}, "description": "The file."}}


def _utilization_route(analyst: Analyst, fmt: str) -> Callable[..., Response]:
    write = UTILIZATION_WRITERS[fmt]

    def export(query: Annotated[UtilizationQuery, Depends(analyst.utilization_query)]) -> Response:
        report = analyst.utilization_report(query)
        window = query.window
        return attachment(write(report), "utilization", fmt, window.since, window.until)

    export.__doc__ = (
        "Each crane's operations and time holding, moving empty, idle and in Error, per "
        "period and over the range (see GET /api/analytics/utilization)."
    )
    return export


def _residences_route(analyst: Analyst, fmt: str) -> Callable[..., Response]:
    write = RESIDENCE_WRITERS[fmt]

    def export(
        window: Annotated[Window, Depends(analyst.window_query)], tz: Zone = None
    ) -> Response:
        report = analyst.residence_report(window, zone_of(tz, analyst.site))
        return attachment(write(report), "residences", fmt, window.since, window.until)

    export.__doc__ = (
        "Each workpiece's residences by region, with the Gantt chart in the PDF and times "
        "on the local clock of `tz` in the XLSX and PDF (see GET /api/analytics/residences)."
    )
    return export
