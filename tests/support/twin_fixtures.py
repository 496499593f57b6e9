"""Helpers for the tests that run the pipeline over the short twin run of ``short_demo_run``
(``tests/integration/conftest.py``): the embedded replay every mode is compared against, and the
stored form of telemetry and facts the comparisons use."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

from backend.domain.events import ActivityObserved, CranePosition, Fact
from backend.domain.timestamps import format_time
from workers.pipeline import ActivityClassifier
from workers.pose import PoseEstimator
from workers.sinks import CollectingSink


def replay_pipeline(
    run: Path, estimator: PoseEstimator, classifier: ActivityClassifier
) -> CollectingSink:
    """The pipeline over every instant of ``run``'s videos (as ``forgetrace sim evaluate`` and
    ``forgetrace ingest --pace fast`` read them), open proposals closed at the end."""
    from backend.sites import load_site
    from workers.file_sources import VideoFileSource
    from workers.perception import FrontEnd
    from workers.pipeline import SitePipeline
    from workers.synchroniser import Synchroniser

    site = load_site(run / "site.yaml")
    sink = CollectingSink()
    pipeline = SitePipeline(site, FrontEnd(site, estimator), classifier, sink)
    sources = [VideoFileSource.from_twin(v.stem, v) for v in sorted(run.glob("cameras/*.mp4"))]
    try:
        for instant in Synchroniser.replay(sources, period_s=1.0 / site.cameras[0].fps):
            pipeline.step(instant.time, instant.frames)
        pipeline.finish()
    finally:
        for source in sources:
            source.close()
    return sink


def position_rows(positions: Iterable[CranePosition]) -> list[tuple[str, str, float, float, float]]:
    """Telemetry as the store keeps it (crane, millisecond time, x, y, z), sorted."""
    return sorted((p.crane, format_time(p.time), p.x, p.y, p.z) for p in positions)


def fact_rows(facts: Iterable[Fact]) -> list[dict[str, Any]]:
    """``ActivityObserved`` facts as JSON without ``recorded`` (set by whoever stored them)."""
    rows = []
    for fact in facts:
        if isinstance(fact, ActivityObserved):
            row = fact.to_json()
            row.pop("recorded", None)
            rows.append(row)
    return sorted(rows, key=lambda row: (row["time"], row["crane"]))
