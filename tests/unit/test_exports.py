"""The export formats: CSV escapes formula-like text, XLSX has typed cells and a chart, PDF has
its pages with readable text. Reports are built from the analytics of a hand-built story."""

from __future__ import annotations

import csv
import io
import zipfile
from datetime import UTC, datetime, timedelta

import openpyxl
import pytest
from pypdf import PdfReader

from backend.domain.analytics import timeline, utilization
from backend.domain.events import ActivityObserved, Fact, WorkpieceRegistered
from backend.domain.periods import parse_shifts, parse_zone, periods
from backend.reports import exports
from backend.reports.exports import ResidenceReport, UtilizationReport, escape_cell
from backend.sites import default_site

SITE = default_site()
START = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)
UNTIL = START + timedelta(hours=2)
SEOUL = parse_zone("Asia/Seoul")
EVIL = '=HYPERLINK("http://evil.example","click")'


def at(seconds: float) -> datetime:
    return START + timedelta(seconds=seconds)


def facts() -> list[Fact]:
    found: list[Fact] = []
    for n in range(3):
        x = 20_000.0 + 2_000.0 * n
        found.append(WorkpieceRegistered(time=at(n), workpiece=f"WP{n}", x=x, y=8_000.0))
        found.append(
            ActivityObserved(
                time=at(600 * n + 60), crane="crane-1", activity="grasp", x=x, y=8_000.0, z=0.0
            )
        )
        found.append(
            ActivityObserved(
                time=at(600 * n + 120),
                crane="crane-1",
                activity="release",
                x=6_000.0 + 11_400.0 * n,
                y=20_000.0,
                z=0.0,
            )
        )
    return found


def utilization_report() -> UtilizationReport:
    line = timeline(facts(), SITE, UNTIL)
    pattern = parse_shifts("early=06:00,late=14:00,night=22:00", SEOUL)
    cut = periods(START, UNTIL, "shift", pattern=pattern)
    return UtilizationReport(
        site=SITE.name,
        since=START,
        until=UNTIL,
        zone=SEOUL,
        by="shift",
        crane_names={"crane-1": EVIL, "crane-2": "@SUM(1+1)"},
        rows=utilization(line, cut, SITE.crane_ids),
        totals=utilization(line, periods(START, UNTIL, "range"), SITE.crane_ids),
    )


def residence_report() -> ResidenceReport:
    line = timeline(facts(), SITE, UNTIL)
    return ResidenceReport(
        site=SITE.name,
        since=START,
        until=UNTIL,
        zone=SEOUL,
        regions=[(r.name, r.kind) for r in SITE.regions],
        residences=line.residences_between(START, UNTIL),
        transits=line.transits_between(START, UNTIL),
    )


@pytest.mark.parametrize(
    ("text", "escaped"),
    [
        ("=1+2", "'=1+2"),
        ("+1", "'+1"),
        ("-1", "'-1"),
        ("@SUM(A1)", "'@SUM(A1)"),
        ("\tx", "'\tx"),
        ("\rx", "'\rx"),
        ("crane-1", "crane-1"),
        ("a=b", "a=b"),
        ("", ""),
    ],
)
def test_formula_like_text_gets_an_apostrophe(text: str, escaped: str) -> None:
    assert escape_cell(text) == escaped


def test_utilization_csv_has_a_header_utf8_and_escaped_crane_names() -> None:
    rows = list(csv.reader(io.StringIO(exports.utilization_csv(utilization_report()).decode())))

    assert tuple(rows[0]) == exports.UTILIZATION_CSV_HEADER
    names = {row[5] for row in rows[1:]}
    assert names == {"'" + EVIL, "'@SUM(1+1)"}
    crane_1 = next(row for row in rows[1:] if row[4] == "crane-1")
    assert (crane_1[0], crane_1[1], crane_1[2]) == (
        "2024-10-01 late",  # 06:00 UTC is 15:00 in Seoul
        "late",
        "2024-10-01T06:00:00.000Z",
    )
    assert (crane_1[6], crane_1[11]) == ("6", "180.0")  # 3 grasps + 3 releases, 3 x 60 s


def test_residences_csv_lists_every_residence_with_open_ones_marked() -> None:
    rows = list(csv.DictReader(io.StringIO(exports.residences_csv(residence_report()).decode())))

    assert [(r["workpiece"], r["region"], r["resting"]) for r in rows] == [
        ("WP0", "yard", "false"),
        ("WP1", "yard", "false"),
        ("WP2", "yard", "false"),
        ("WP0", "furnace-1", "true"),
        ("WP1", "furnace-2", "true"),
        ("WP2", "furnace-3", "true"),
    ]
    assert rows[0]["duration_s"] == "60.0"
    assert rows[0]["end"] == "2024-10-01T06:01:00.000Z"


def test_utilization_xlsx_has_typed_cells_text_never_a_formula_and_a_chart() -> None:
    content = exports.utilization_xlsx(utilization_report())
    book = openpyxl.load_workbook(io.BytesIO(content))

    summary = book["Summary"]
    header = [c.value for c in summary[1]]
    assert "Holding (h)" in header
    assert "Utilization" in header
    crane_1 = list(summary[2])
    assert crane_1[1].value == EVIL
    assert crane_1[1].data_type == "s"
    assert crane_1[2].value == 6
    assert isinstance(crane_1[2].value, int)
    assert crane_1[7].value == pytest.approx(180 / 3600)
    assert crane_1[12].number_format == "0.0%"
    by_period = book["By period"]
    assert by_period["C1"].value == "Start (Asia/Seoul)"
    assert by_period["C2"].value == datetime(2024, 10, 1, 15, 0)  # 06:00 UTC in Seoul
    assert by_period["C2"].is_date
    with zipfile.ZipFile(io.BytesIO(content)) as archive:
        assert any(name.startswith("xl/charts/chart") for name in archive.namelist())


def test_residences_xlsx_has_three_sheets_and_a_chart_of_time_by_region() -> None:
    content = exports.residences_xlsx(residence_report())
    book = openpyxl.load_workbook(io.BytesIO(content))

    assert book.sheetnames == ["Residences", "Transits", "By region"]
    first = [c.value for c in book["Residences"][2]]
    assert first[:3] == ["WP0", "yard", "yard"]
    assert first[5] == datetime(2024, 10, 1, 15, 0)
    assert first[7] is False
    assert first[8] == pytest.approx(1.0)  # minutes
    regions = {row[0].value: row[1].value for row in book["By region"].iter_rows(min_row=2)}
    assert regions == {"furnace-1": 1, "furnace-2": 1, "furnace-3": 1, "yard": 3}
    with zipfile.ZipFile(io.BytesIO(content)) as archive:
        assert any(name.startswith("xl/charts/chart") for name in archive.namelist())


def test_residences_pdf_has_the_gantt_and_the_region_page() -> None:
    reader = PdfReader(io.BytesIO(exports.residences_pdf(residence_report())))

    assert len(reader.pages) == 2
    gantt = reader.pages[0].extract_text()
    assert "workpiece residence" in gantt
    assert "WP2" in gantt
    assert "furnace-3" in gantt
    assert "Residence time by region" in reader.pages[1].extract_text()


def test_a_long_gantt_is_split_over_pages() -> None:
    line = timeline(
        [
            WorkpieceRegistered(time=at(n), workpiece=f"WP{n:03d}", x=1_000.0 + 100 * n, y=1_000.0)
            for n in range(exports.GANTT_ROWS_PER_PAGE + 1)
        ],
        SITE,
        UNTIL,
    )
    report = residence_report()
    longer = ResidenceReport(report.site, START, UNTIL, SEOUL, report.regions, line.residences, [])

    reader = PdfReader(io.BytesIO(exports.residences_pdf(longer)))

    assert len(reader.pages) == 3


def test_utilization_pdf_has_the_totals_and_a_page_by_period() -> None:
    reader = PdfReader(io.BytesIO(exports.utilization_pdf(utilization_report())))

    assert len(reader.pages) == 1  # two hours of one shift: a single period, no second page
    text = reader.pages[0].extract_text()
    assert "crane utilization" in text
    assert "6 operations" in text


def test_empty_reports_still_render() -> None:
    line = timeline([], SITE, UNTIL)
    empty = ResidenceReport(SITE.name, START, UNTIL, SEOUL, [], [], [])
    rows = utilization(line, periods(START, UNTIL, "range"), SITE.crane_ids)
    usage = UtilizationReport(SITE.name, START, UNTIL, SEOUL, "range", {}, rows, rows)

    for content in (
        exports.residences_csv(empty),
        exports.residences_xlsx(empty),
        exports.residences_pdf(empty),
        exports.utilization_csv(usage),
        exports.utilization_xlsx(usage),
        exports.utilization_pdf(usage),
    ):
        assert content
