"""The API's Prometheus metrics (``GET /metrics``, ``backend.api.operations``).

Each app gets its own ``CollectorRegistry``, not prometheus-client's global one: tests and the
demo build several apps in one process, and a global registry would refuse the second app's
metrics as duplicates (and mix their counts).

What is counted and where:

- ``forgetrace_events_appended_total{type}``: facts written to the log by this process (ingest
  batches and operators' commands), by fact type. A resent duplicate is not counted: it wrote
  nothing. Counted where the append happens, not in the projection, so that a restart (which
  folds the whole log again) does not count history a second time.
- ``forgetrace_ingest_batches_total{outcome}`` and ``forgetrace_ingest_lag_seconds``: ingest
  batches, and for each fact appended the seconds from its ``time`` to its append (how far
  perception runs behind the shop).
- ``forgetrace_log_head`` and ``forgetrace_projection_position``: the log's last position and
  the last one the live projection folded; their difference is the projection's backlog.
- ``forgetrace_live_clients``: Server-Sent Events clients connected.
- ``forgetrace_camera_fps{camera}`` and ``forgetrace_camera_up{camera}``: each camera's frame
  rate and whether it is live, as ingest last reported (``backend.camera_board``; 0 once the
  report is stale).
- ``forgetrace_http_requests_total{method,route,status}`` and
  ``forgetrace_http_request_duration_seconds{method,route}``: by route *template*
  (``/api/cranes/{crane}/trajectory``), never the raw path, so crane names and workpiece ids
  cannot blow up the number of series; anything no route matched is ``route="<unmatched>"``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping
from datetime import datetime
from typing import TypeAlias

from prometheus_client import CollectorRegistry, Counter, Histogram, generate_latest
from prometheus_client.core import GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

from backend.domain.events import Fact

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"
"""The text exposition format's media type."""
UNMATCHED_ROUTE = "<unmatched>"

# Perception reports a fact seconds after it happened; a minute or more means a worker is
# spooling or the pipeline cannot keep up.
LAG_BUCKETS = (0.5, 1.0, 2.5, 5.0, 10.0, 20.0, 30.0, 60.0, 120.0, 300.0, 900.0, 3600.0)
LATENCY_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)


Reading: TypeAlias = tuple[str, Callable[[], float | None]]
LabelledReading: TypeAlias = tuple[str, str, Callable[[], Mapping[str, float]]]


class _Gauges(Collector):
    """Gauges read when scraped: nothing has to keep them up to date."""

    def __init__(self, readings: dict[str, Reading], labelled: dict[str, LabelledReading]) -> None:
        self.readings, self.labelled = readings, labelled

    def collect(self) -> Iterable[Metric]:
        for name, (documentation, read) in self.readings.items():
            try:
                value = read()
            except Exception:  # a store that is down must not fail the whole scrape
                value = None
            if value is not None:
                yield GaugeMetricFamily(name, documentation, value=value)
        for name, (documentation, label, read_all) in self.labelled.items():
            family = GaugeMetricFamily(name, documentation, labels=[label])
            for key, value in read_all().items():
                family.add_metric([key], value)
            yield family

    def describe(self) -> Iterable[Metric]:
        # Describing without reading: registering must not query the store.
        return [GaugeMetricFamily(name, doc) for name, (doc, _) in self.readings.items()] + [
            GaugeMetricFamily(name, doc, labels=[label])
            for name, (doc, label, _) in self.labelled.items()
        ]


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        self.events_appended = Counter(
            "forgetrace_events_appended",
            "Facts appended to the event log by this process, by fact type.",
            ["type"],
            registry=self.registry,
        )
        self.ingest_batches = Counter(
            "forgetrace_ingest_batches",
            "Ingest batches of facts received, by outcome (appended, conflict).",
            ["outcome"],
            registry=self.registry,
        )
        self.ingest_lag = Histogram(
            "forgetrace_ingest_lag_seconds",
            "Seconds from a fact's time in the shop to its append to the log.",
            buckets=LAG_BUCKETS,
            registry=self.registry,
        )
        self.requests = Counter(
            "forgetrace_http_requests",
            "HTTP requests answered, by method, route template and status.",
            ["method", "route", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "forgetrace_http_request_duration_seconds",
            "Seconds from a request's arrival to the end of its answer, by route template.",
            ["method", "route"],
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        self._gauges: dict[str, Reading] = {}
        self._labelled: dict[str, LabelledReading] = {}
        self.registry.register(_Gauges(self._gauges, self._labelled))

    def gauge(self, name: str, documentation: str, read: Callable[[], float | None]) -> None:
        """A gauge whose value ``read`` gives at each scrape (None: leave it out this time)."""
        self._gauges[name] = (documentation, read)

    def labelled_gauge(
        self, name: str, documentation: str, label: str, read: Callable[[], Mapping[str, float]]
    ) -> None:
        """A gauge with one series per key of what ``read`` gives at each scrape."""
        self._labelled[name] = (documentation, label, read)

    def appended(self, facts: Iterable[Fact], ingested_at: datetime | None = None) -> None:
        """Count facts just written to the log; with ``ingested_at`` (facts from perception,
        not operators' commands, which are timed when sent) also how late each arrived."""
        for fact in facts:
            self.events_appended.labels(type=fact.type).inc()
            if ingested_at is not None:
                lag = (ingested_at - fact.time).total_seconds()
                self.ingest_lag.observe(max(lag, 0.0))  # a clock ahead of ours is not late

    def request(self, method: str, route: str, status: int, seconds: float) -> None:
        self.requests.labels(method=method, route=route, status=str(status)).inc()
        self.latency.labels(method=method, route=route).observe(seconds)

    def exposition(self) -> bytes:
        return generate_latest(self.registry)


def appended_facts(
    facts: list[Fact], positions: tuple[int, ...], head: int, appended: int
) -> Iterator[Fact]:
    """The facts of a batch that an append wrote now: those at positions after the old head.

    A duplicate (already in the log, or repeated in the batch) maps to an existing position or
    to the first copy's, so each written fact is yielded once.
    """
    old_head = head - appended
    seen: set[int] = set()
    for fact, position in zip(facts, positions, strict=True):
        if position > old_head and position not in seen:
            seen.add(position)
            yield fact
