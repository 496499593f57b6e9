"""The supervised per-site process behind ``forgetrace ingest`` (issue 5 item 5).

The stateful, cheap half of the pipeline runs here, one process per site: the cameras' sources
(``workers.site_sources``), the synchroniser, tracking, localization and proposals
(``workers.pipeline.SitePipeline``); its output goes to the backend's ingest API through an
``Emitter`` (batched, spooled to disk while the backend is away, resent). Pose and
classification run in process (embedded) or as Celery tasks (``workers.remote``): the caller
builds the pipeline, this module only drives it.

``SiteIngest.run(stop)`` steps the pipeline over the synchroniser's instants until the sources
end (files) or ``stop`` is set (a signal), while the emitter sends from a thread of its own so a
slow or absent backend never holds perception up. Camera health is logged when a camera's
state changes (a drop is a warning) and summarised every ``health_every_s``; with
``health_file`` the latest health of every camera is also written there as JSON (atomically),
for a supervisor or a status page to read. With a ``reporter`` (``workers.camera_reports``)
the health and each camera's latest annotated frame go to the backend's camera page as well.

At the end of the input the open proposals are closed and decided (``SitePipeline.finish``);
on a stop they are not: an interval cut short by a restart is not a handling. Either way the
emitter is then given ``drain_s`` to deliver everything (the spool keeps what it could not,
for the next start) and closed.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from workers.camera_reports import CameraReporter
from workers.emit import Emitter
from workers.pipeline import SitePipeline
from workers.sources import CameraHealth, CameraState, FrameSource
from workers.synchroniser import Synchroniser

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class IngestReport:
    steps: int
    facts: int
    positions: int
    ended: bool
    """True when the input ended; False when stopped."""
    pending_batches: int
    """Batches still in the spool at exit (sent on the next start)."""


class SiteIngest:
    """Drives one site's pipeline from its sources to the emitter (module docstring)."""

    def __init__(
        self,
        pipeline: SitePipeline,
        sources: Sequence[FrameSource],
        synchroniser: Synchroniser,
        emitter: Emitter,
        *,
        health_every_s: float = 30.0,
        health_file: Path | None = None,
        drain_s: float = 30.0,
        reporter: CameraReporter | None = None,
    ) -> None:
        self.pipeline, self.sources, self.synchroniser = pipeline, list(sources), synchroniser
        self.emitter = emitter
        self.health_every_s, self.health_file, self.drain_s = health_every_s, health_file, drain_s
        self.reporter = reporter
        self._states: dict[str, CameraState] = {}
        self._last_summary = -float("inf")

    def run(self, stop: threading.Event) -> IngestReport:
        sending_stop = threading.Event()
        sender = threading.Thread(
            target=self.emitter.run, args=(sending_stop,), name="emitter", daemon=True
        )
        sender.start()
        if self.reporter is not None:
            self.reporter.start()
        ended, steps = False, 0
        try:
            instants = iter(self.synchroniser)
            while not stop.is_set():
                mark = time.perf_counter()
                instant = next(instants, None)
                decode_s = time.perf_counter() - mark
                health = self._watch_health()
                if instant is None:
                    ended = True
                    break
                if stop.is_set():
                    break
                result = self.pipeline.step(instant.time, instant.frames, decode_s=decode_s)
                steps += 1
                if self.reporter is not None:
                    self.reporter.offer(health, instant.frames, result.perceived)
            if ended:
                self.pipeline.finish()
            else:
                open_runs = sum(
                    self.pipeline.proposals.open_run(crane) is not None
                    for crane in self.pipeline.site.crane_ids
                )
                log.info("stopped; %d open proposal(s) left undecided", open_runs)
        finally:
            sending_stop.set()
            sender.join()
            pending = self._drain()
            for source in self.sources:
                source.close()
            health = self._watch_health(force=True)
            if self.reporter is not None:
                self.reporter.offer(health, force=True)  # the page shows the cameras closed
                self.reporter.stop()
        counts = self.pipeline.counts
        return IngestReport(steps, counts.facts, counts.positions, ended, pending)

    def _drain(self) -> int:
        """Deliver what is buffered and spooled, for up to ``drain_s``; close the emitter."""
        deadline = time.monotonic() + self.drain_s
        try:
            report = self.emitter.flush(ignore_backoff=True)
            while report.pending and time.monotonic() < deadline:
                time.sleep(min(0.5, max(0.0, deadline - time.monotonic())))
                report = self.emitter.flush(ignore_backoff=True)
        finally:
            pending = self.emitter.close().pending
        if pending:
            log.warning("%d batch(es) still spooled; they are sent on the next start", pending)
        return pending

    def _watch_health(self, force: bool = False) -> list[CameraHealth]:
        health = [source.health() for source in self.sources]
        finished = {source.camera_id for source in self.sources if source.finished}
        changed = False
        for camera in health:
            before = self._states.get(camera.camera_id)
            if before is camera.state:
                continue
            changed = True
            self._states[camera.camera_id] = camera.state
            expected = camera.state is CameraState.LIVE or camera.camera_id in finished
            if before is None and camera.state is CameraState.CONNECTING:
                expected = True
            level = logging.INFO if expected else logging.WARNING  # a drop is a warning
            log.log(
                level,
                "camera %s (%s): %s -> %s%s",
                camera.camera_id,
                camera.source,
                before.value if before else "start",
                camera.state.value,
                # the last error outlives a recovery in the health; not news once live again
                f" ({camera.last_error})"
                if camera.last_error and camera.state is not CameraState.LIVE
                else "",
            )
        now = time.monotonic()
        if force or now - self._last_summary >= self.health_every_s:
            self._last_summary = now
            log.info(
                "cameras: %s",
                ", ".join(
                    f"{h.camera_id} {h.state.value} {h.frames_received} frames"
                    f"{f' {h.reconnects} reconnects' if h.reconnects else ''}"
                    for h in health
                ),
            )
            changed = True
        if changed and self.health_file is not None:
            write_health(self.health_file, health)
        return health


def health_json(health: Sequence[CameraHealth]) -> dict[str, Any]:
    """Cameras' health by id, as JSON (times ISO 8601)."""
    out: dict[str, Any] = {}
    for camera in health:
        row = asdict(camera)
        row["state"] = camera.state.value
        row["last_frame_time"] = (
            camera.last_frame_time.isoformat() if camera.last_frame_time else None
        )
        out[camera.camera_id] = row
    return out


def write_health(path: Path, health: Sequence[CameraHealth]) -> None:
    temporary = path.with_name(f".{path.name}.tmp")
    temporary.write_text(json.dumps({"cameras": health_json(health)}, indent=1), "utf-8")
    os.replace(temporary, path)
