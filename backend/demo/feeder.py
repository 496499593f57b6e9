"""Plays the scripted demo cycles into an event store at real pace (or faster, for tests).

Fact times are the wall clock at which the cycle started plus the script's offsets, so the live
map shows "now". Telemetry goes to the telemetry table, facts to the log; each fact is appended
when the script says it becomes known, which for activity primitives is after the crane's stop
ends, as perception would report it.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from datetime import UTC, datetime, timedelta
from itertools import groupby

from backend.demo.scenario import Emission, cycle
from backend.domain.events import CranePosition
from backend.store.base import EventStore
from backend.store.errors import StoreClosed

log = logging.getLogger(__name__)


def _utc_now() -> datetime:
    return datetime.now(UTC)


class DemoFeeder:
    def __init__(
        self,
        store: EventStore,
        speed: float = 1.0,
        clock: Callable[[], datetime] = _utc_now,
        cycles: int | None = None,
    ) -> None:
        if speed <= 0:
            raise ValueError("speed must be positive")
        self.store = store
        self.speed = speed
        self.clock = clock
        self.cycles = cycles
        self.emitted = 0

    def run(self, stop: threading.Event) -> None:
        number = 1
        try:
            while not stop.is_set() and (self.cycles is None or number <= self.cycles):
                self._play(cycle(number, self.clock()), stop)
                number += 1
        except StoreClosed:
            return

    def _play(self, timeline: list[Emission], stop: threading.Event) -> None:
        started = self.clock()
        for at_s, group in groupby(timeline, key=lambda e: e.at_s):
            due = started + timedelta(seconds=at_s / self.speed)
            wait_s = (due - self.clock()).total_seconds()
            if wait_s > 0 and stop.wait(wait_s):
                return
            batch = list(group)
            positions = [e.fact for e in batch if isinstance(e.fact, CranePosition)]
            facts = [e.fact for e in batch if not e.telemetry]
            if positions:
                self.store.append_positions(positions)
            if facts:
                self.store.append(facts)
            self.emitted += len(batch)
