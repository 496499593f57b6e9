"""``forgetrace evaluate``: score detected derived events against annotated ground truth.

The command-line edge of ``backend.domain.metrics`` (the paper's section 4.3: EDA by
equation 12, localization error at ``Release``, detection latency). It reads two JSONL files of
derived events, prints the report as JSON (``--json``, the DESIGN.md contract) or as a table for
people, and can draw the Fig. 9 / Fig. 10 figure (``--plot``).

Exit codes: 0 on success; 2 for a usage error or an input that cannot be read (a missing file,
a malformed line, an unknown type or an invalid field), with a message on stderr naming the file
and the line.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from backend.cli.common import UsageError, read_jsonl
from backend.domain.events import DerivedEvent, parse_derived
from backend.domain.metrics import DEFAULT_TOLERANCES_S, EdaPoint, EvaluationReport, evaluate

PROG = "forgetrace evaluate"
EXIT_OK = 0
EXIT_BAD_INPUT = 2

TABLE_TOLERANCES_S: tuple[float, ...] = (0, 1, 2, 5, 10, 15, 20, 30, 33, 45, 60)
"""The rows the table for people shows when the default 0..60 s tolerances are used."""


def register(subparsers: Any) -> None:
    """Add the ``evaluate`` parser to ``forgetrace``'s sub-commands."""
    parser = subparsers.add_parser(
        "evaluate",
        help="score detected events against ground truth (EDA, localization error, latency)",
        description=(
            "Score detected derived events against annotated ground truth: event detection "
            "accuracy per time tolerance (the paper's eq. 12) for cranes and workpieces, xy "
            "localization error at Release, and detection latency where detections carry "
            "'recorded'."
        ),
    )
    parser.add_argument(
        "--truth", required=True, type=Path, metavar="GT.jsonl", help="ground-truth events"
    )
    parser.add_argument(
        "--detected", required=True, type=Path, metavar="DT.jsonl", help="detected events"
    )
    parser.add_argument(
        "--tolerances",
        type=parse_tolerances,
        default=DEFAULT_TOLERANCES_S,
        metavar="S,S,...",
        help="time tolerances in seconds, comma-separated (default: 0 to 60 in steps of 1)",
    )
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument(
        "--plot",
        type=Path,
        metavar="FILE.png",
        help="also write the EDA curves and error histogram",
    )
    parser.set_defaults(handler=run)


def parse_tolerances(text: str) -> tuple[float, ...]:
    """``"0,5,10,33"`` -> ``(0.0, 5.0, 10.0, 33.0)``; refuses non-numbers, negatives, inf, nan."""
    tolerances = []
    for item in text.split(","):
        item = item.strip()
        try:
            value = float(item)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number of seconds: {item!r}") from None
        if not math.isfinite(value) or value < 0:
            raise argparse.ArgumentTypeError(f"a tolerance must be >= 0 seconds, got {item!r}")
        tolerances.append(value)
    return tuple(tolerances)


def read_derived_events(path: Path) -> list[DerivedEvent]:
    """Every derived event in a JSONL file; ``UsageError`` names the file and the line."""
    return [event for _, event in read_jsonl(path, parse_derived)]


def run(args: argparse.Namespace) -> int:
    """The handler: read, score, print, optionally plot."""
    try:
        truth = read_derived_events(args.truth)
        detected = read_derived_events(args.detected)
        report = evaluate(truth, detected, args.tolerances)
        if args.plot is not None:
            _write_plot(report, args.plot)
    except UsageError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.json:
        print(json.dumps(report.to_json()))
    else:
        is_default = tuple(args.tolerances) == DEFAULT_TOLERANCES_S
        print(format_report(report, TABLE_TOLERANCES_S if is_default else None))
    return EXIT_OK


def _write_plot(report: EvaluationReport, path: Path) -> None:
    from backend.reports.plots import write_validation_figure  # matplotlib only when asked

    try:
        write_validation_figure(report, path)
    except OSError as exc:
        raise UsageError(f"{path}: cannot write the figure: {exc.strerror or exc}") from exc


def format_report(report: EvaluationReport, rows_s: tuple[float, ...] | None = None) -> str:
    """The report as a table for people; ``rows_s`` picks the tolerances shown (default all)."""
    crane_total, workpiece_total = report.crane[0], report.workpiece[0]
    lines = [
        "Event detection accuracy (eq. 12), matched / truth events",
        f"  crane:     {crane_total.truth_count} truth, {crane_total.detected_count} detected",
        f"  workpiece: {workpiece_total.truth_count} truth, "
        f"{workpiece_total.detected_count} detected",
        "",
        f"  {'Δt (s)':>8}  {'crane':>16}  {'workpiece':>16}",
    ]
    wanted = None if rows_s is None else {float(s) for s in rows_s}
    for crane, workpiece in zip(report.crane, report.workpiece, strict=True):
        if wanted is not None and crane.tolerance_s not in wanted:
            continue
        lines.append(f"  {crane.tolerance_s:>8g}  {_cell(crane):>16}  {_cell(workpiece):>16}")
    lines.append("")

    localization = report.localization
    if localization.count == 0:
        lines.append("Localization at Release: no matched Release pairs with coordinates")
    else:
        lines.append(
            f"Localization at Release: {_count(localization.count, 'pair')}, "
            f"mean {localization.mean_mm:.1f} mm, std {localization.std_mm:.1f} mm, "
            f"{100 * (localization.share_under_800mm or 0.0):.1f}% under 800 mm"
        )
    latency = report.latency
    if latency is None:
        lines.append("Latency: not measured (no matched detection carries 'recorded')")
    else:
        lines.append(
            f"Latency: {_count(latency.count, 'event')}, median {latency.median_s:.1f} s, "
            f"p95 {latency.p95_s:.1f} s, mean {latency.mean_s:.1f} s"
        )
    return "\n".join(lines)


def _cell(point: EdaPoint) -> str:
    return f"{100 * point.eda:5.1f}% ({point.matched}/{point.truth_count})"


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"
