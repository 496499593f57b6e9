"""The demo's shop: the twin's ``demo`` day seen through the real perception pipeline, live.

``demo_run(cache)`` generates the twin's ``demo`` scenario once (``DEMO_SEED``, never a training
or evaluation seed) into the cache folder and reuses it afterwards; a generation cut off half way
is thrown away, not reused. ``TwinFeeder`` then plays that run into an event store the way a
plant runs: its three camera videos read at real pace (``speed`` times faster if asked) through
``workers.pipeline.SitePipeline`` (pose, tracking, localization, proposals, the activity
classifier), the telemetry and the recognised primitives appended as they are decided, and the
workpieces registered and dispatched when the run's MES feed says so (the non-perceived facts of
its truth, never its true ``ActivityObserved``). With ``cameras`` (the API's board) the camera
page gets each camera's health and annotated latest frame, as ``forgetrace ingest`` sends them.

Times are moved to "now": every fact and position is shifted by the wall clock's distance from
the run's start when playing began, so the live map and the Gantt show the present shift. The
event ids the pipeline chose are kept, so they still name the run's instants.
"""

from __future__ import annotations

import logging
import shutil
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path

from backend.camera_board import CameraBoard, CameraFrame, CameraReport
from backend.domain.events import ActivityObserved, CranePosition, Fact
from backend.domain.site import Site
from backend.projector import LiveProjector
from backend.store.base import EventStore
from backend.store.errors import StoreClosed
from backend.store.evidence import EvidenceStore, Keyframe, evidence_beside
from sim.mes_feed import mes_facts
from workers.camera_reports import CameraReporter, CameraUpdate, Delivery
from workers.loads import StoreLoads
from workers.pipeline import ActivityClassifier, CarryClassifier, Decision, SitePipeline
from workers.pose import PoseEstimator

log = logging.getLogger(__name__)

DEMO_SCENARIO = "demo"
DEMO_SEED = 42
"""Not among the training days (101-116, 201-212) nor the held-out evaluation day (1001)."""
RUN_MARKER = "run.json"
"""Written last by ``sim.generate``: a folder without it is an unfinished generation."""


def demo_run(
    cache: Path, *, workers: int | None = None, log_line: Callable[[str], None] = print
) -> Path:
    """The cached demo run folder, generated first if it is not there (minutes, once)."""
    from sim.generate import generate
    from sim.scenario import load_scenario

    run_dir = cache / f"{DEMO_SCENARIO}-{DEMO_SEED}"
    if (run_dir / RUN_MARKER).is_file():
        return run_dir
    partial = cache / f"{run_dir.name}.partial"
    shutil.rmtree(partial, ignore_errors=True)
    cache.mkdir(parents=True, exist_ok=True)
    log_line(
        f"forgetrace demo: generating the twin's {DEMO_SCENARIO} day (seed {DEMO_SEED}) once, "
        f"into {run_dir}; later demos reuse it"
    )
    last = [-1]

    def progress(stage: str, done: int, total: int) -> None:
        percent = 100 * done // max(1, total)
        if percent // 10 != last[0]:
            last[0] = percent // 10
            log_line(f"forgetrace demo: {stage} {percent} %")

    generate(load_scenario(DEMO_SCENARIO), DEMO_SEED, None, partial, progress, workers=workers)
    shutil.rmtree(run_dir, ignore_errors=True)
    partial.rename(run_dir)
    return run_dir


def _utc_now() -> datetime:
    return datetime.now(UTC)


@dataclass
class ShiftedStoreSink:
    """The pipeline's output appended to a store with every time moved by ``offset``."""

    store: EventStore
    offset: timedelta
    evidence: EvidenceStore | None = None
    """Where each fact's keyframes go (the store's own database, as the API reads them)."""
    facts: int = 0
    positions_stored: int = 0

    def positions(self, positions: Sequence[CranePosition]) -> None:
        if positions:
            moved = [p.model_copy(update={"time": p.time + self.offset}) for p in positions]
            self.positions_stored += self.store.append_positions(moved)

    def fact(self, fact: ActivityObserved, decision: Decision) -> None:
        self.store.append([fact.model_copy(update={"time": fact.time + self.offset})])
        self.facts += 1
        if self.evidence is not None and decision.evidence:
            self.evidence.put(
                [
                    Keyframe(fact.event_id, i.camera, i.kind, i.time + self.offset, i.jpeg)
                    for i in decision.evidence
                ]
            )


def board_delivery(board: CameraBoard, offset: timedelta) -> Delivery:
    """Camera reports handed to the API's board in this process, times moved to now."""

    def deliver(update: CameraUpdate) -> None:
        board.report(
            [
                CameraReport(
                    camera=health.camera_id,
                    state=health.state.value,
                    fps=health.fps,
                    frames_received=health.frames_received,
                    last_frame_time=None
                    if health.last_frame_time is None
                    else health.last_frame_time + offset,
                    reconnects=health.reconnects,
                    last_error=health.last_error,
                )
                for health in update.health
            ]
        )
        for camera, (taken, jpeg) in update.frames.items():
            board.show_frame(camera, CameraFrame(taken + offset, jpeg))

    return deliver


@dataclass
class TwinFeeder:
    """Plays a generated run's videos through the pipeline into ``store`` (module docstring)."""

    run_dir: Path
    store: EventStore
    site: Site
    estimator: PoseEstimator
    classifier: ActivityClassifier
    speed: float = 1.0
    clock: Callable[[], datetime] = _utc_now
    cameras: CameraBoard | None = None
    """Where the camera page's health and frames go (the API's ``app.state.cameras``)."""
    projector: LiveProjector | None = None
    """The store's live projection (the API's ``app.state.projector``), which the pipeline's
    reach-in rule reads each crane's load from; None: one of the feeder's own."""
    carry: CarryClassifier | None = None
    """The carry witness's classifier (``workers.pipeline``); None: no witness."""
    finished: threading.Event = field(default_factory=threading.Event)

    def __post_init__(self) -> None:
        if self.speed <= 0:
            raise ValueError(f"speed {self.speed}: must be positive")

    def run(self, stop: threading.Event) -> None:
        try:
            self._play(stop)
        except StoreClosed:
            log.info("demo feed: the store closed, stopping")
        finally:
            self.finished.set()

    def _play(self, stop: threading.Event) -> None:
        from workers.file_sources import VideoFileSource
        from workers.perception import FrontEnd
        from workers.synchroniser import Synchroniser

        videos = sorted((self.run_dir / "cameras").glob("*.mp4"))
        if not videos:
            raise FileNotFoundError(f"{self.run_dir / 'cameras'}: no camera videos (*.mp4)")
        feed = sorted(mes_facts(self.run_dir / "truth" / "facts.jsonl"), key=lambda fact: fact.time)
        sources = [VideoFileSource.from_twin(video.stem, video) for video in videos]
        try:
            start = min(source.first_time for source in sources)
            offset = timedelta(milliseconds=round((self.clock() - start).total_seconds() * 1000))
            sink = ShiftedStoreSink(self.store, offset, evidence_beside(self.store))
            pipeline = SitePipeline(
                self.site,
                FrontEnd(self.site, self.estimator),
                self.classifier,
                sink,
                loads=StoreLoads(self.projector or LiveProjector(self.store, self.site)),
                carry=self.carry,
            )
            reporter = None
            if self.cameras is not None:
                reporter = CameraReporter(board_delivery(self.cameras, offset))
            period_s = 1.0 / self.site.cameras[0].fps
            began = time.monotonic()
            pending = 0
            for instant in Synchroniser.replay(sources, realtime=False, period_s=period_s):
                due = began + (instant.time - start).total_seconds() / self.speed
                if stop.wait(max(0.0, due - time.monotonic())):
                    return
                pending = self._register(feed, pending, instant.time, offset)
                result = pipeline.step(instant.time, instant.frames)
                if reporter is not None:
                    health = [source.health() for source in sources]
                    reporter.offer(health, instant.frames, result.perceived)
            pipeline.finish()
            if reporter is not None:
                reporter.offer([source.health() for source in sources], force=True)
            self._register(feed, pending, datetime.max.replace(tzinfo=UTC), offset)
            log.info(
                "demo feed: the run is over (%d facts, %d positions)",
                sink.facts,
                sink.positions_stored,
            )
        finally:
            for source in sources:
                source.close()

    def _register(self, feed: list[Fact], first: int, until: datetime, offset: timedelta) -> int:
        """Append the MES facts from ``first`` on whose time has come; the next index."""
        last = first
        while last < len(feed) and feed[last].time <= until:
            last += 1
        if last > first:
            self.store.append(
                [fact.model_copy(update={"time": fact.time + offset}) for fact in feed[first:last]]
            )
        return last
