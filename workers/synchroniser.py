"""The synchroniser: the cameras' frames as one instant of the site a period (issue 5).

At a fixed period (1 s for the paper's 1 FPS) ``Synchroniser`` hands out one ``SyncedInstant``:
the time and the frame of every camera whose newest frame is fresh (younger than the staleness
limit, one period by default); a stale or silent camera is left out of that instant, which is
what ``FrontEnd.step`` expects of a camera with no frame. Its time comes from a ``Clock``: the
``WallClock`` live, a ``ReplayClock`` over a recording's timeline for files (as fast as asked,
or at real pace).
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Protocol

from workers.file_sources import FileSource
from workers.sources import FrameSource, Image


class Clock(Protocol):
    """The synchroniser's time: the wall clock live, a replayed timeline for files."""

    def now(self) -> datetime: ...

    def sleep_until(self, instant: datetime) -> None: ...


class WallClock:
    """UTC now; sleeps for real."""

    def now(self) -> datetime:
        return datetime.now(UTC)

    def sleep_until(self, instant: datetime) -> None:
        time.sleep(max(0.0, (instant - self.now()).total_seconds()))


class ReplayClock:
    """A recording's timeline from ``start``: at real pace (``realtime``) or as fast as asked."""

    def __init__(self, start: datetime, realtime: bool = False) -> None:
        self.start, self.realtime = start, realtime
        self._began: float | None = None  # the wall moment of ``start``: when first asked
        self._virtual = start

    def now(self) -> datetime:
        if self.realtime:
            if self._began is None:
                self._began = time.monotonic()
            return self.start + timedelta(seconds=time.monotonic() - self._began)
        return self._virtual

    def sleep_until(self, instant: datetime) -> None:
        if self.realtime:
            time.sleep(max(0.0, (instant - self.now()).total_seconds()))
        else:
            self._virtual = max(self._virtual, instant)


@dataclass(frozen=True)
class SyncedInstant:
    """One instant of the site: the fresh frames by camera id, and the cameras left out."""

    time: datetime
    frames: dict[str, Image]
    left_out: tuple[str, ...]


class Synchroniser:
    """Every ``period_s`` one ``SyncedInstant`` of the sources' fresh frames.

    A frame is fresh when it is younger than ``stale_after_s`` at the instant (default: one
    period, so a camera contributes only a frame from that instant's period and a camera that
    missed it, a dropped frame or a stalled stream, is left out instead of repeating itself).
    Live, an instant the consumer was too slow for is skipped, not bunched up (``missed``
    counts them). Iteration ends when every source is finished and none has a fresh
    frame; a live one never finishes until closed.
    """

    def __init__(
        self,
        sources: Sequence[FrameSource],
        clock: Clock,
        period_s: float = 1.0,
        stale_after_s: float | None = None,
        start: datetime | None = None,
    ) -> None:
        ids = [s.camera_id for s in sources]
        if not ids:
            raise ValueError("a synchroniser needs at least one source")
        if len(set(ids)) != len(ids):
            raise ValueError(f"two sources for one camera: {', '.join(sorted(ids))}")
        if not period_s > 0:
            raise ValueError(f"period_s must be positive, got {period_s}")
        self.sources, self.clock, self.period = list(sources), clock, timedelta(seconds=period_s)
        self.stale_after = timedelta(seconds=period_s if stale_after_s is None else stale_after_s)
        self.start = start
        self.missed = 0

    @classmethod
    def replay(
        cls, sources: Sequence[FileSource], realtime: bool = False, period_s: float = 1.0
    ) -> Synchroniser:
        """Files from their earliest first frame, as fast as possible or at real pace."""
        start = min(s.first_time for s in sources)
        return cls(sources, ReplayClock(start, realtime), period_s, start=start)

    def instant(self, at: datetime) -> SyncedInstant:
        """The fresh frames at ``at``."""
        frames: dict[str, Image] = {}
        for source in self.sources:
            frame = source.latest(at)
            if frame is not None and at - frame.time < self.stale_after:
                frames[source.camera_id] = frame.image
        left_out = tuple(s.camera_id for s in self.sources if s.camera_id not in frames)
        return SyncedInstant(at, frames, left_out)

    def __iter__(self) -> Iterator[SyncedInstant]:
        at = self.clock.now() if self.start is None else self.start
        while True:
            self.clock.sleep_until(at)
            synced = self.instant(at)
            if not synced.frames and all(s.finished for s in self.sources):
                return
            yield synced
            at += self.period
            behind = (self.clock.now() - at) // self.period
            if behind > 0:
                self.missed += behind
                at += behind * self.period
