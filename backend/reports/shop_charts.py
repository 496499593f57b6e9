"""Charts of the shop's analytics: the residence Gantt of the paper's Fig. 12 and crane utilization.

Like ``backend.reports.plots``, each function draws on a ``matplotlib.figure.Figure`` with an
Agg canvas of its own (no pyplot, no global backend switch, nothing at import time), so the
API can render them in request threads. The exports put them into PDF pages.
"""

from __future__ import annotations

from collections.abc import Sequence
from datetime import datetime
from typing import Any
from zoneinfo import ZoneInfo

import matplotlib.dates
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from backend.domain.analytics import CraneUtilization, Residence

# matplotlib.dates has no annotations: reached through Any, its floats typed where they land.
_mdates: Any = matplotlib.dates
A4_LANDSCAPE_IN = (11.69, 8.27)
_OUTSIDE = "outside"
# Colours per region kind, shades per region of that kind: the furnaces read as one group,
# as the paper's Fig. 12 groups Yard, Furnace and Forging Station.
_KIND_COLOURS: dict[str, tuple[str, ...]] = {
    "yard": ("#8c9bab",),
    "furnace": ("#d62728", "#ff7f0e", "#e377c2", "#bcbd22", "#8c564b", "#f7b6d2"),
    "forging": ("#2ca02c", "#98df8a"),
    "exit": ("#1f77b4",),
}
_FALLBACK = ("#9467bd", "#17becf", "#7f7f7f", "#c5b0d5")
_STATUS_COLOURS = {
    "Holding": "#d62728",
    "Moving empty": "#ff7f0e",
    "Idle": "#c7c7c7",
    "Error": "#7f7f7f",
}


def region_colours(regions: Sequence[tuple[str, str]]) -> dict[str, str]:
    """A colour per region name, given (name, kind) in site order."""
    used: dict[str, int] = {}
    colours: dict[str, str] = {}
    for name, kind in regions:
        palette = _KIND_COLOURS.get(kind, _FALLBACK)
        colours[name] = palette[used.get(kind, 0) % len(palette)]
        used[kind] = used.get(kind, 0) + 1
    colours[_OUTSIDE] = "#444444"
    return colours


def _new_figure() -> Figure:
    figure = Figure(figsize=A4_LANDSCAPE_IN, layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def residence_gantt(
    residences: Sequence[Residence],
    workpieces: Sequence[str],
    regions: Sequence[tuple[str, str]],
    since: datetime,
    until: datetime,
    zone: ZoneInfo,
    title: str,
) -> Figure:
    """One row per workpiece (in the given order, top down), a bar per residence clipped to
    the window, coloured by region; times on the shop's local clock."""
    figure = _new_figure()
    axes = figure.subplots()
    colours = region_colours(regions)
    rows = {piece: index for index, piece in enumerate(workpieces)}
    shown: dict[str, None] = {}
    for residence in residences:
        row = rows.get(residence.workpiece)
        if row is None:
            continue
        left = _day_number(max(residence.start, since), zone)
        right = _day_number(min(residence.end or until, until), zone)
        region = residence.region or _OUTSIDE
        shown[region] = None
        axes.barh(
            row,
            right - left,
            left=left,
            height=0.7,
            color=colours.get(region, "#444444"),
            edgecolor="white",
            linewidth=0.4,
        )
    axes.set_yticks(range(len(workpieces)), labels=list(workpieces), fontsize=7)
    axes.set_ylim(len(workpieces) - 0.5 if workpieces else 0.5, -0.5)
    axes.set_xlim(_day_number(since, zone), _day_number(until, zone))
    locator = _mdates.AutoDateLocator()
    axes.xaxis.set_major_locator(locator)
    axes.xaxis.set_major_formatter(_mdates.ConciseDateFormatter(locator))
    axes.set_xlabel(f"Time ({zone.key})")
    axes.set_ylabel("Workpiece")
    axes.grid(True, axis="x", alpha=0.3)
    axes.set_title(title)
    if not workpieces:
        axes.text(
            0.5,
            0.5,
            "no residences in this range",
            ha="center",
            va="center",
            transform=axes.transAxes,
        )
    order = [name for name, _ in regions if name in shown]
    if _OUTSIDE in shown:
        order.append(_OUTSIDE)
    if order:
        handles = [Patch(color=colours[name], label=name) for name in order]
        axes.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    return figure


def region_totals_chart(totals: Sequence[tuple[str, int, float]], title: str) -> Figure:
    """Total residence hours per region (bars), with the number of residences on each."""
    figure = _new_figure()
    axes = figure.subplots()
    names = [name for name, _, _ in totals]
    hours = [seconds / 3600.0 for _, _, seconds in totals]
    bars = axes.bar(names, hours, color="#8c9bab")
    for bar, (_, count, _) in zip(bars, totals, strict=True):
        axes.annotate(
            f"{count} residences",
            (bar.get_x() + bar.get_width() / 2, bar.get_height()),
            ha="center",
            va="bottom",
            fontsize=8,
        )
    axes.set_ylabel("Residence time in range (h)")
    axes.set_title(title)
    axes.grid(True, axis="y", alpha=0.3)
    if not totals:
        axes.text(
            0.5,
            0.5,
            "no residences in this range",
            ha="center",
            va="center",
            transform=axes.transAxes,
        )
    return figure


def utilization_chart(
    totals: Sequence[CraneUtilization], names: dict[str, str], title: str
) -> Figure:
    """Per crane, stacked hours holding / moving empty / idle / in Error over the range, with
    the handling operations written above each bar (the paper's "300 operations, 2.75 h")."""
    figure = _new_figure()
    axes = figure.subplots()
    labels = [names.get(u.crane, u.crane) for u in totals]
    parts = {
        "Holding": [u.holding_s / 3600.0 for u in totals],
        "Moving empty": [u.moving_empty_s / 3600.0 for u in totals],
        "Idle": [u.idle_s / 3600.0 for u in totals],
        "Error": [u.error_s / 3600.0 for u in totals],
    }
    bottom = [0.0] * len(totals)
    for name, values in parts.items():
        # Bars at indices, names as tick labels: two cranes of one name stay two bars.
        axes.bar(range(len(totals)), values, bottom=bottom, color=_STATUS_COLOURS[name], label=name)
        bottom = [b + v for b, v in zip(bottom, values, strict=True)]
    for index, u in enumerate(totals):
        axes.annotate(
            f"{u.operations} operations, {u.busy_s / 3600.0:.2f} h busy "
            f"({100 * u.utilization:.0f}%)",
            (index, bottom[index]),
            ha="center",
            va="bottom",
            fontsize=9,
        )
    axes.set_xticks(range(len(totals)), labels=labels)
    # Headroom above the tallest bar for its annotation and the legend.
    axes.set_ylim(0, max([*bottom, 0.0]) * 1.25 or 1.0)
    axes.set_ylabel("Hours")
    axes.set_title(title)
    axes.grid(True, axis="y", alpha=0.3)
    axes.legend(loc="upper right")
    return figure


def utilization_by_period_chart(
    rows: Sequence[CraneUtilization], names: dict[str, str], title: str
) -> Figure:
    """Busy hours per period, one bar per crane side by side."""
    figure = _new_figure()
    axes = figure.subplots()
    labels: list[str] = []
    for row in rows:
        if row.period.label not in labels:
            labels.append(row.period.label)
    cranes: list[str] = []
    for row in rows:
        if row.crane not in cranes:
            cranes.append(row.crane)
    width = 0.8 / max(len(cranes), 1)
    for offset, crane in enumerate(cranes):
        busy = {r.period.label: r.busy_s / 3600.0 for r in rows if r.crane == crane}
        positions = [i + offset * width for i in range(len(labels))]
        axes.bar(
            positions,
            [busy.get(label, 0.0) for label in labels],
            width=width,
            label=names.get(crane, crane),
        )
    axes.set_xticks(
        [i + 0.4 - width / 2 for i in range(len(labels))],
        labels=labels,
        rotation=45,
        ha="right",
        fontsize=7,
    )
    axes.set_ylabel("Busy (h)")
    axes.set_title(title)
    axes.grid(True, axis="y", alpha=0.3)
    axes.legend(loc="upper right")
    return figure


def _day_number(moment: datetime, zone: ZoneInfo) -> float:
    # Matplotlib's date axis would convert aware times back to UTC: draw local wall time.
    number: float = _mdates.date2num(moment.astimezone(zone).replace(tzinfo=None))
    return number
