"""Manager's exports of the analytics: CSV, XLSX and PDF, for utilization and residences.

- **CSV** (for scripts): UTF-8, one header row, times ISO 8601 UTC as everywhere in forgetrace,
  durations in seconds with the unit in the column name (``holding_s``). Text cells that a
  spreadsheet could run as a formula (a leading ``=``, ``+``, ``-``, ``@``, tab or carriage
  return, OWASP "CSV injection") get a leading apostrophe. Numbers are written by us, never
  from text, so they are left as they are (a negative coordinate stays a number).
- **XLSX** (for people): typed cells: times as Excel datetimes on the report's local clock
  (Excel has no time zones; the zone is in the header), durations as numbers in hours or
  minutes named in the header, counts as integers, utilization as a percentage. Every text
  cell is stored as a string, never a formula, whatever it starts with. One bar chart each.
- **PDF**: the charts of ``backend.reports.shop_charts`` on A4 landscape pages, assembled with
  matplotlib's ``PdfPages`` (no other dependency).

The reports hold only analytics (workpieces, regions, cranes, times): nothing of the site's
cameras, so their sources and credentials cannot reach an export.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any
from zoneinfo import ZoneInfo

import matplotlib
from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.figure import Figure
from openpyxl import Workbook
from openpyxl.cell.cell import Cell
from openpyxl.chart import BarChart, Reference
from openpyxl.utils import get_column_letter
from openpyxl.worksheet.worksheet import Worksheet

from backend.domain.analytics import CraneUtilization, Residence, Transit, region_totals
from backend.domain.timestamps import format_time
from backend.reports import shop_charts

FORMULA_TRIGGERS = ("=", "+", "-", "@", "\t", "\r")
GANTT_ROWS_PER_PAGE = 40
"""Workpieces per Gantt page: more and the row labels overlap on A4."""
_HOURS = "0.00"
_MINUTES = "0.0"
_PERCENT = "0.0%"
_DATETIME = "yyyy-mm-dd hh:mm:ss"


@dataclass(frozen=True, slots=True)
class UtilizationReport:
    site: str
    since: datetime
    until: datetime
    zone: ZoneInfo
    by: str
    crane_names: dict[str, str]
    rows: Sequence[CraneUtilization]
    """Per period and crane."""
    totals: Sequence[CraneUtilization]
    """Per crane over the whole range."""


@dataclass(frozen=True, slots=True)
class ResidenceReport:
    site: str
    since: datetime
    until: datetime
    zone: ZoneInfo
    regions: Sequence[tuple[str, str]]
    """(name, kind) of the site's regions, in site order."""
    residences: Sequence[Residence]
    transits: Sequence[Transit]

    def workpieces(self) -> list[str]:
        """In order of their first residence in the range: the Gantt's rows."""
        order: dict[str, None] = {}
        for residence in self.residences:
            order.setdefault(residence.workpiece, None)
        return list(order)


def escape_cell(value: str) -> str:
    """A text cell made safe to open in a spreadsheet (OWASP CSV injection)."""
    return "'" + value if value.startswith(FORMULA_TRIGGERS) else value


def _csv(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> bytes:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\r\n")
    writer.writerow(header)
    for row in rows:
        writer.writerow(
            ["" if v is None else escape_cell(v) if isinstance(v, str) else v for v in row]
        )
    return buffer.getvalue().encode("utf-8")


def _time(value: datetime | None) -> str | None:
    return None if value is None else format_time(value)


# -- utilization ------------------------------------------------------------------------

UTILIZATION_CSV_HEADER = (
    "period", "shift", "period_start", "period_end", "crane", "crane_name", "operations",
    "grasps", "releases", "recoveries", "fails", "holding_s", "moving_empty_s", "busy_s",
    "idle_s", "error_s", "period_s", "utilization", "telemetry_samples",
)  # fmt: skip


def _utilization_values(report: UtilizationReport, u: CraneUtilization) -> list[Any]:
    return [
        u.period.label, u.period.shift, u.period.start, u.period.end, u.crane,
        report.crane_names.get(u.crane, u.crane), u.operations, u.grasps, u.releases,
        u.recoveries, u.fails, u.holding_s, u.moving_empty_s, u.busy_s, u.idle_s, u.error_s,
        u.period.length_s, u.utilization, u.telemetry_samples,
    ]  # fmt: skip


def utilization_csv(report: UtilizationReport) -> bytes:
    rows = []
    for u in report.rows:
        values = _utilization_values(report, u)
        values[2], values[3] = _time(values[2]), _time(values[3])
        values[17] = round(values[17], 6)
        rows.append(values)
    return _csv(UTILIZATION_CSV_HEADER, rows)


def utilization_xlsx(report: UtilizationReport) -> bytes:
    book = Workbook()
    zone = report.zone.key
    summary = book.active
    assert summary is not None
    summary.title = "Summary"
    _write(summary, [
        ["Crane", "Name", "Operations", "Grasps", "Releases", "Recoveries", "Fails",
         "Holding (h)", "Moving empty (h)", "Idle (h)", "Error (h)", "Busy (h)", "Utilization"],
    ])  # fmt: skip
    for u in report.totals:
        _append(summary, [
            u.crane, report.crane_names.get(u.crane, u.crane), u.operations, u.grasps,
            u.releases, u.recoveries, u.fails, _h(u.holding_s), _h(u.moving_empty_s),
            _h(u.idle_s), _h(u.error_s), _h(u.busy_s), u.utilization,
        ], {8: _HOURS, 9: _HOURS, 10: _HOURS, 11: _HOURS, 12: _HOURS, 13: _PERCENT})  # fmt: skip
    notes_row = summary.max_row + 2
    for offset, note in enumerate((
        f"Site: {report.site}",
        f"Range: {format_time(report.since)} to {format_time(report.until)} (UTC)",
        "Operations are Grasp + Release events; recoveries and fails are counted apart.",
        "Busy = holding + moving empty (idle but travelling, from telemetry).",
    )):  # fmt: skip
        _set(summary.cell(row=notes_row + offset, column=1), note)
    if report.totals:
        chart = BarChart()
        chart.type = "col"
        chart.grouping = "stacked"
        chart.overlap = 100
        chart.title = "Crane utilization"
        chart.y_axis.title = "Hours"
        last = 1 + len(report.totals)
        data = Reference(summary, min_col=8, max_col=11, min_row=1, max_row=last)
        chart.add_data(data, titles_from_data=True)
        chart.set_categories(Reference(summary, min_col=2, min_row=2, max_row=last))
        summary.add_chart(chart, f"A{notes_row + 6}")

    sheet = book.create_sheet("By period")
    _write(sheet, [
        ["Period", "Shift", f"Start ({zone})", f"End ({zone})", "Crane", "Name", "Operations",
         "Grasps", "Releases", "Recoveries", "Fails", "Holding (h)", "Moving empty (h)",
         "Busy (h)", "Idle (h)", "Error (h)", "Period (h)", "Utilization", "Telemetry samples"],
    ])  # fmt: skip
    for u in report.rows:
        _append(sheet, [
            u.period.label, u.period.shift, _local(u.period.start, report.zone),
            _local(u.period.end, report.zone), u.crane, report.crane_names.get(u.crane, u.crane),
            u.operations, u.grasps, u.releases, u.recoveries, u.fails, _h(u.holding_s),
            _h(u.moving_empty_s), _h(u.busy_s), _h(u.idle_s), _h(u.error_s),
            _h(u.period.length_s), u.utilization, u.telemetry_samples,
        ], {3: _DATETIME, 4: _DATETIME, 12: _HOURS, 13: _HOURS, 14: _HOURS, 15: _HOURS,
            16: _HOURS, 17: _HOURS, 18: _PERCENT})  # fmt: skip
    return _save(book)


def utilization_pdf(report: UtilizationReport) -> bytes:
    title = _range_title(f"{report.site}: crane utilization", report)
    figures = [shop_charts.utilization_chart(report.totals, report.crane_names, title)]
    if len({u.period.label for u in report.rows}) > 1:
        figures.append(
            shop_charts.utilization_by_period_chart(
                report.rows, report.crane_names, f"Busy hours by {report.by}"
            )
        )
    return _pdf(figures, title)


# -- residences -------------------------------------------------------------------------

RESIDENCE_CSV_HEADER = (
    "workpiece", "region", "region_kind", "x_mm", "y_mm", "start", "end", "resting",
    "duration_s", "in_range_s", "ended_by",
)  # fmt: skip


def residences_csv(report: ResidenceReport) -> bytes:
    rows = [
        [
            r.workpiece, r.region, r.region_kind, r.x_mm, r.y_mm, _time(r.start), _time(r.end),
            "true" if r.end is None else "false", r.duration_s(report.until),
            r.within_s(report.since, report.until), r.ended_by,
        ]
        for r in report.residences
    ]  # fmt: skip
    return _csv(RESIDENCE_CSV_HEADER, rows)


def residences_xlsx(report: ResidenceReport) -> bytes:
    book = Workbook()
    zone = report.zone.key
    sheet = book.active
    assert sheet is not None
    sheet.title = "Residences"
    _write(sheet, [
        ["Workpiece", "Region", "Region kind", "x (mm)", "y (mm)", f"Start ({zone})",
         f"End ({zone})", "Still resting", "Duration (min)", "In range (min)", "Ended by"],
    ])  # fmt: skip
    for r in report.residences:
        _append(sheet, [
            r.workpiece, r.region, r.region_kind, r.x_mm, r.y_mm, _local(r.start, report.zone),
            _local(r.end, report.zone), r.end is None, _min(r.duration_s(report.until)),
            _min(r.within_s(report.since, report.until)), r.ended_by,
        ], {6: _DATETIME, 7: _DATETIME, 9: _MINUTES, 10: _MINUTES})  # fmt: skip

    transits = book.create_sheet("Transits")
    _write(transits, [
        ["Workpiece", "Crane", "From", "To", f"Start ({zone})", f"End ({zone})",
         "Duration (min)"],
    ])  # fmt: skip
    for t in report.transits:
        _append(transits, [
            t.workpiece, t.crane, t.from_region, t.to_region, _local(t.start, report.zone),
            _local(t.end, report.zone), _min(t.duration_s(report.until)),
        ], {5: _DATETIME, 6: _DATETIME, 7: _MINUTES})  # fmt: skip

    regions = book.create_sheet("By region")
    _write(regions, [["Region", "Residences", "Residence time in range (h)"]])
    totals = region_totals(report.residences, report.since, report.until)
    for name, count, seconds in totals:
        _append(regions, [name, count, _h(seconds)], {3: _HOURS})
    if totals:
        chart = BarChart()
        chart.type = "col"
        chart.title = "Residence time by region"
        chart.y_axis.title = "Hours"
        last = 1 + len(totals)
        chart.add_data(
            Reference(regions, min_col=3, min_row=1, max_row=last), titles_from_data=True
        )
        chart.set_categories(Reference(regions, min_col=1, min_row=2, max_row=last))
        regions.add_chart(chart, "E2")
    return _save(book)


def residences_pdf(report: ResidenceReport) -> bytes:
    title = _range_title(f"{report.site}: workpiece residence", report)
    pieces = report.workpieces()
    pages = [
        pieces[i : i + GANTT_ROWS_PER_PAGE] for i in range(0, len(pieces), GANTT_ROWS_PER_PAGE)
    ]
    figures: list[Figure] = []
    for number, page in enumerate(pages or [[]], start=1):
        suffix = f" ({number}/{len(pages)})" if len(pages) > 1 else ""
        figures.append(
            shop_charts.residence_gantt(
                report.residences, page, report.regions, report.since, report.until,
                report.zone, title + suffix,
            )
        )  # fmt: skip
    totals = region_totals(report.residences, report.since, report.until)
    figures.append(shop_charts.region_totals_chart(totals, "Residence time by region"))
    return _pdf(figures, title)


# -- writing ----------------------------------------------------------------------------


def _h(seconds: float) -> float:
    return seconds / 3600.0


def _min(seconds: float) -> float:
    return seconds / 60.0


def _local(moment: datetime | None, zone: ZoneInfo) -> datetime | None:
    # Excel datetimes carry no zone: write the shop's wall clock, named in the header.
    return None if moment is None else moment.astimezone(zone).replace(tzinfo=None)


def _set(cell: Cell, value: Any, number_format: str | None = None) -> None:
    cell.value = value
    if isinstance(value, str):
        # openpyxl stores a string that starts with '=' as a formula: force plain text.
        cell.data_type = "s"
    if number_format is not None and value is not None:
        cell.number_format = number_format


def _write(sheet: Worksheet, rows: Sequence[Sequence[Any]]) -> None:
    for row in rows:
        _append(sheet, row, {})
    for column in range(1, sheet.max_column + 1):
        sheet.column_dimensions[get_column_letter(column)].width = 16
    sheet.freeze_panes = "A2"


def _append(sheet: Worksheet, values: Sequence[Any], formats: dict[int, str]) -> None:
    row = sheet.max_row + 1 if sheet.max_row > 1 or sheet.cell(1, 1).value is not None else 1
    for column, value in enumerate(values, start=1):
        _set(sheet.cell(row=row, column=column), value, formats.get(column))


def _save(book: Workbook) -> bytes:
    buffer = io.BytesIO()
    book.save(buffer)
    return buffer.getvalue()


def _range_title(what: str, report: UtilizationReport | ResidenceReport) -> str:
    zone = report.zone
    start = report.since.astimezone(zone).strftime("%Y-%m-%d %H:%M")
    end = report.until.astimezone(zone).strftime("%Y-%m-%d %H:%M")
    return f"{what}, {start} to {end} ({zone.key})"


def _pdf(figures: Sequence[Figure], title: str) -> bytes:
    buffer = io.BytesIO()
    # TrueType text instead of Type 3 glyphs, so the PDF's text can be searched and copied;
    # no creation date, so one report renders to the same bytes every time.
    with (
        matplotlib.rc_context({"pdf.fonttype": 42}),
        PdfPages(
            buffer, metadata={"Title": title, "Creator": "forgetrace", "CreationDate": None}
        ) as pages,
    ):
        for figure in figures:
            pages.savefig(figure)
    return buffer.getvalue()
