"""Where the site pipeline's output goes (``workers.pipeline.PipelineSink`` implementations).

- ``StoreSink``: the embedded mode (DESIGN.md principle 6) appends straight to the event store
  (facts to the log, positions to the telemetry table). It takes anything with the store's two
  append methods, so this module imports no store (principle 4: workers import only the domain);
  it keeps no keyframes (they live beside the log, ``backend.store.evidence``).
- ``EmitterSink``: the distributed mode sends to the backend's ingest API through
  ``workers.emit.Emitter`` (batched, spooled while the backend is away, resent), each fact's
  keyframes with it.
- ``CollectingSink``: keeps everything in memory with each fact's ``Decision``: tests, and
  ``forgetrace sim evaluate``, which folds the facts itself and charges latency from the
  decisions.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from backend.domain.events import ActivityObserved, CranePosition, Fact
from workers.evidence import evidence_json
from workers.pipeline import Decision


class FactStore(Protocol):
    """What ``StoreSink`` needs of ``backend.store.EventStore``."""

    def append(self, facts: Iterable[Fact], expected_position: int | None = None) -> Any: ...

    def append_positions(self, positions: Sequence[CranePosition]) -> int: ...


class FactEmitter(Protocol):
    """What ``EmitterSink`` needs of ``workers.emit.Emitter``."""

    def emit_fact(self, fact: Fact) -> None: ...

    def emit_position(self, position: CranePosition) -> None: ...

    def emit_evidence(self, item: Mapping[str, Any]) -> None: ...


@dataclass
class StoreSink:
    """Appends each fact and each step's positions to an event store, in process."""

    store: FactStore

    def positions(self, positions: Sequence[CranePosition]) -> None:
        if positions:
            self.store.append_positions(positions)

    def fact(self, fact: ActivityObserved, decision: Decision) -> None:
        self.store.append([fact])


@dataclass
class EmitterSink:
    """Queues facts and positions on an ``Emitter`` for the backend's ingest API."""

    emitter: FactEmitter

    def positions(self, positions: Sequence[CranePosition]) -> None:
        for position in positions:
            self.emitter.emit_position(position)

    def fact(self, fact: ActivityObserved, decision: Decision) -> None:
        self.emitter.emit_fact(fact)
        for image in decision.evidence:
            self.emitter.emit_evidence(evidence_json(fact.event_id, image))


@dataclass
class CollectingSink:
    """Keeps the telemetry and the facts, each with the ``Decision`` that made it."""

    telemetry: list[CranePosition] = field(default_factory=list)
    facts: list[tuple[ActivityObserved, Decision]] = field(default_factory=list)

    def positions(self, positions: Sequence[CranePosition]) -> None:
        self.telemetry.extend(positions)

    def fact(self, fact: ActivityObserved, decision: Decision) -> None:
        self.facts.append((fact, decision))
