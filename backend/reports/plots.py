"""Validation figures: the EDA curves of the paper's Fig. 9 and the error histogram of Fig. 10.

``validation_figure`` draws an ``EvaluationReport`` (equation 12 and the localization error at
``Release``) on a ``matplotlib.figure.Figure`` with an Agg canvas of its own: no pyplot, no
global backend switch, nothing done at import time, so it is safe inside a server or a test run.
"""

from __future__ import annotations

from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from backend.domain.metrics import MIN_WORKPIECE_LENGTH_MM, EdaPoint, EvaluationReport


def _eda_percent(points: tuple[EdaPoint, ...]) -> tuple[list[float], list[float]]:
    return [p.tolerance_s for p in points], [100.0 * p.eda for p in points]


def validation_figure(report: EvaluationReport) -> Figure:
    """A two-panel figure: EDA (%) over Δt for cranes and workpieces; Release errors (mm)."""
    figure = Figure(figsize=(11.0, 4.2), layout="constrained")
    FigureCanvasAgg(figure)
    eda_axes, error_axes = figure.subplots(1, 2)

    for points, label, marker in (
        (report.crane, "Crane", "o"),
        (report.workpiece, "Workpiece", "s"),
    ):
        tolerances, eda = _eda_percent(points)
        eda_axes.plot(tolerances, eda, marker=marker, markersize=3, linewidth=1.5, label=label)
    eda_axes.set_xlabel("Time tolerance Δt (s)")
    eda_axes.set_ylabel("EDA (%)")
    eda_axes.set_ylim(0, 105)
    eda_axes.set_title("Event detection accuracy (eq. 12)")
    eda_axes.grid(True, alpha=0.3)
    eda_axes.legend(loc="lower right")

    errors = report.localization.errors_mm
    if errors:
        bin_width_mm = 100.0
        top = max(max(errors), MIN_WORKPIECE_LENGTH_MM) + bin_width_mm
        bins = [bin_width_mm * k for k in range(int(top // bin_width_mm) + 1)]
        error_axes.hist(errors, bins=bins, color="tab:blue", edgecolor="white")
        share = report.localization.share_under_800mm or 0.0
        title = f"Localization error at Release (n={len(errors)}, {100 * share:.1f}% < 800 mm)"
    else:
        error_axes.text(
            0.5,
            0.5,
            "no matched Release pairs with coordinates",
            ha="center",
            va="center",
            transform=error_axes.transAxes,
        )
        title = "Localization error at Release (n=0)"
    error_axes.axvline(
        MIN_WORKPIECE_LENGTH_MM,
        color="tab:red",
        linestyle="--",
        label=f"{MIN_WORKPIECE_LENGTH_MM:.0f} mm (min. workpiece length)",
    )
    error_axes.set_xlabel("Error in xy (mm)")
    error_axes.set_ylabel("Release events")
    error_axes.yaxis.set_major_locator(MaxNLocator(integer=True))
    error_axes.set_title(title)
    error_axes.legend(loc="upper right")
    return figure


def write_validation_figure(report: EvaluationReport, path: Path, *, dpi: int = 120) -> None:
    """Render ``validation_figure`` to ``path`` (the format follows the suffix, e.g. PNG)."""
    validation_figure(report).savefig(path, dpi=dpi)
