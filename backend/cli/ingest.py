"""``forgetrace ingest --site SITE``: the supervised per-site perception process (issue 5).

    forgetrace ingest --site SITE [--backend URL] [--token-file F] [--broker URL]
                      [--spool DIR] [--pace real|fast] [--until-end] [--health-file F]
                      [--carry-model FILE]

Reads every camera of the site file from the source it names (RTSP, a video file, an image
folder: ``workers.site_sources``), synchronises them, runs the pipeline and posts telemetry and
``ActivityObserved`` facts to the backend's ingest API with an ingest token
(``forgetrace users token create --scope ingest``; ``--token-file`` or
``FORGETRACE_INGEST_TOKEN``), batched and spooled to ``--spool`` while the backend is away
(``workers.site_ingest`` drives it). Pose and classification run in this process by default
(embedded); with ``--broker`` (or ``FORGETRACE_BROKER_URL``) they are Celery tasks for
``forgetrace worker`` processes (``workers.remote``).

Files are replayed on their own timeline, at real pace or as fast as the machine allows
(``--pace``); streams are read live. With ``--until-end`` the process exits once the files end
and what it produced is delivered (exit 1 if some of it is still spooled after
``--drain-timeout``); without it, it then waits for a signal, still sending. SIGTERM or SIGINT
stops it cleanly: the current step finishes, the emitter sends what it has (or spools it), and
it exits 0. Settings not given as options come from ``FORGETRACE_*`` (``backend.settings``).
``--carry-model`` turns on the carry witness (``workers.pipeline``, ``workers.carrying``),
which runs in this process in either mode.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING

from backend.cli.common import UsageError, fail, site_from_option, time_option

if TYPE_CHECKING:
    from backend.domain.site import Site
    from backend.settings import Settings
    from workers.carrying import OnnxCarryClassifier
    from workers.pipeline import ActivityClassifier
    from workers.pose import PoseEstimator
    from workers.site_ingest import IngestReport, SiteIngest
    from workers.sources import FrameSource
    from workers.synchroniser import Synchroniser

log = logging.getLogger("forgetrace.ingest")

TOKEN_VARIABLE = "FORGETRACE_INGEST_TOKEN"


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "ingest",
        help="run one site's perception: cameras in, telemetry and facts to the backend",
        description="The per-site perception process: the site's cameras through the "
        "pipeline, telemetry and activity facts to the backend's ingest API.",
    )
    parser.add_argument("--site", required=True, help="the site file (cameras with sources)")
    parser.add_argument("--backend", help="the API's URL (default: $FORGETRACE_BACKEND_URL)")
    parser.add_argument("--token-file", type=Path, help=f"the ingest token (or ${TOKEN_VARIABLE})")
    parser.add_argument(
        "--broker", help="redis://... to run pose and classification on Celery workers"
    )
    parser.add_argument("--spool", type=Path, help="spool folder (default: var/spool/SITE)")
    parser.add_argument("--pace", choices=("real", "fast"), default="real", help="for files")
    parser.add_argument("--until-end", action="store_true", help="exit when the files end")
    parser.add_argument("--start", help="start time of videos without a frame log (default: now)")
    parser.add_argument("--pose-model", type=Path, help="default: $FORGETRACE_POSE_MODEL")
    parser.add_argument("--activity-model", type=Path, help="default: $FORGETRACE_ACTIVITY_MODEL")
    parser.add_argument(
        "--carry-model",
        type=Path,
        help="run the carry witness (workers.carrying) in process with this ONNX model "
        "(models/carry.onnx); off unless given",
    )
    parser.add_argument("--health-file", type=Path, help="keep the cameras' health here (JSON)")
    parser.add_argument("--health-every", type=float, default=30.0, help="seconds between logs")
    parser.add_argument("--batch-size", type=int, default=500, help="items per ingest request")
    parser.add_argument("--flush-interval", type=float, default=2.0, help="seconds")
    parser.add_argument("--drain-timeout", type=float, default=30.0, help="seconds at the end")
    parser.add_argument("--task-timeout", type=float, help="seconds to wait for a task's result")
    parser.add_argument("--threads", type=int, default=1, help="ONNX Runtime threads, embedded")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s %(message)s")
    stop = threading.Event()
    with _stopped_by_signals(stop):
        try:
            return _ingest(args, stop)
        except UsageError as exc:
            return fail(f"ingest: {exc}")


def _ingest(args: argparse.Namespace, stop: threading.Event) -> int:
    from pydantic import ValidationError

    from backend.settings import load_settings
    from workers.camera_reports import CameraReporter, http_delivery
    from workers.emit import Emitter, SpoolBusy
    from workers.loads import BackendLoads
    from workers.perception import FrontEnd
    from workers.pipeline import SitePipeline
    from workers.sinks import EmitterSink
    from workers.site_ingest import SiteIngest
    from workers.sources import SourceError

    try:
        settings = load_settings(
            broker_url=args.broker,
            backend_url=args.backend,
            pose_model=args.pose_model,
            activity_model=args.activity_model,
        )
    except ValidationError as exc:
        raise UsageError(str(exc)) from exc
    site = site_from_option(args.site)
    token = _token(args.token_file, settings.ingest_token)
    start = time_option(args.start, "--start") if args.start else datetime.now(UTC)
    estimator, classifier = _perception(settings, args)
    carry = _carry(args.carry_model, args.threads)
    spool = args.spool or Path("var") / "spool" / site.name
    try:
        sources, synchroniser = _sources(site, start, realtime=args.pace == "real")
    except SourceError as exc:
        raise UsageError(str(exc)) from exc
    try:
        emitter = Emitter(
            settings.backend_url,
            token,
            spool,
            batch_size=args.batch_size,
            flush_interval_s=args.flush_interval,
        )
    except SpoolBusy as exc:
        for source in sources:
            source.close()
        raise UsageError(str(exc)) from exc
    # the backend's crane states, operators' corrections included, decide reach-ins first
    loads = BackendLoads(settings.backend_url, token)
    pipeline = SitePipeline(
        site,
        FrontEnd(site, estimator),
        classifier,
        EmitterSink(emitter),
        loads=loads,
        carry=carry,
    )
    mode = f"distributed via {settings.broker_url}" if settings.broker_url else "embedded"
    log.info(
        "site %s: %d camera(s), %s, posting to %s, spool %s",
        site.name,
        len(sources),
        mode,
        settings.backend_url,
        spool,
    )
    ingest = SiteIngest(
        pipeline,
        sources,
        synchroniser,
        emitter,
        health_every_s=args.health_every,
        health_file=args.health_file,
        drain_s=args.drain_timeout,
        reporter=CameraReporter(http_delivery(settings.backend_url, token)),
    )
    report = _run_until(ingest, stop, args.until_end)
    log.info(
        "site %s: %d steps, %d positions, %d facts; %s; %d batch(es) left in the spool",
        site.name,
        report.steps,
        report.positions,
        report.facts,
        "input ended" if report.ended else "stopped",
        report.pending_batches,
    )
    return 1 if report.ended and report.pending_batches else 0


def _run_until(ingest: SiteIngest, stop: threading.Event, until_end: bool) -> IngestReport:
    report = ingest.run(stop)
    if report.ended and not until_end:
        log.info("the input ended; waiting for a signal to exit")
        stop.wait()
    return report


def _token(path: Path | None, from_settings: str | None) -> str:
    if path is not None:
        try:
            token = path.read_text(encoding="utf-8").strip()
        except OSError as exc:
            raise UsageError(f"--token-file {path}: {exc.strerror or exc}") from exc
        if not token:
            raise UsageError(f"--token-file {path}: empty")
        return token
    if not from_settings:  # FORGETRACE_INGEST_TOKEN (backend.settings)
        raise UsageError(
            f"no ingest token: give --token-file or set {TOKEN_VARIABLE} "
            "(forgetrace users token create --name NAME --scope ingest)"
        )
    return from_settings


def _carry(path: Path | None, threads: int) -> OnnxCarryClassifier | None:
    """The carry witness's classifier: in process even with a broker, as it reads the crops
    ingest cuts every step (a 146 k-parameter network, a few crops a step)."""
    if path is None:
        return None
    from workers.carrying import CarryModelError, OnnxCarryClassifier

    try:
        return OnnxCarryClassifier(path, threads)
    except CarryModelError as exc:
        raise UsageError(str(exc)) from exc


def _perception(
    settings: Settings, args: argparse.Namespace
) -> tuple[PoseEstimator, ActivityClassifier]:
    """The pose estimator and classifier: in process, or Celery tasks with a broker."""
    if settings.broker_url is None:
        from workers.activity import ActivityModelError, OnnxActivityClassifier
        from workers.perception import pipeline_estimator
        from workers.pose import PoseModelError

        try:
            return (
                pipeline_estimator(settings.pose_model, args.threads),
                OnnxActivityClassifier(settings.activity_model, args.threads),
            )
        except (PoseModelError, ActivityModelError) as exc:
            raise UsageError(str(exc)) from exc
    from workers.celery_app import BrokerConfig, create_celery_app
    from workers.remote import (
        BrokerUnreachable,
        CeleryActivityClassifier,
        CeleryPoseEstimator,
        check_broker,
    )

    config = BrokerConfig.from_settings(settings)
    app = create_celery_app(config)
    try:
        check_broker(app)
    except BrokerUnreachable as exc:
        raise UsageError(str(exc)) from exc
    timeout_s = args.task_timeout or config.visibility_timeout_s + config.time_limit_s + 30
    return CeleryPoseEstimator(app, timeout_s), CeleryActivityClassifier(app, timeout_s)


def _sources(site: Site, start: datetime, realtime: bool) -> tuple[list[FrameSource], Synchroniser]:
    """Every camera's source; files replayed on their timeline, streams live (not both)."""
    from workers.file_sources import FileSource
    from workers.rtsp import RtspSource
    from workers.site_sources import source_for_camera
    from workers.synchroniser import Synchroniser, WallClock

    sources: list[FrameSource] = []
    try:
        for camera in site.cameras:
            sources.append(source_for_camera(camera, start=start))
        files = [s for s in sources if isinstance(s, FileSource)]
        period_s = 1.0 / site.cameras[0].fps
        if len(files) == len(sources):
            return sources, Synchroniser.replay(files, realtime=realtime, period_s=period_s)
        if files:
            raise UsageError(
                f"cameras {', '.join(s.camera_id for s in files)} are files and the others "
                "streams: a site is ingested from files or live, not both"
            )
        for source in sources:
            if isinstance(source, RtspSource):
                source.start()
        return sources, Synchroniser(sources, WallClock(), period_s)
    except BaseException:
        for source in sources:
            source.close()
        raise


@contextmanager
def _stopped_by_signals(stop: threading.Event) -> Iterator[None]:
    """SIGTERM and SIGINT set ``stop`` (a second one is not special: the step in hand and the
    drain still finish, within ``--drain-timeout``)."""

    def handle(signum: int, frame: FrameType | None) -> None:
        log.info("signal %s: stopping", signal.Signals(signum).name)
        stop.set()

    previous = {s: signal.signal(s, handle) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
