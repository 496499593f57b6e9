"""``forgetrace ingest`` reads what each crane holds from the backend (``GET
/api/ingest/cranes``, ``workers.loads.BackendLoads``): the real API under uvicorn on loopback,
a real SQLite store, a worker's token. An operator's correction reaches the pipeline this way;
a backend that is behind, away or refusing the token says nothing, and the pipeline's own
belief decides."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta

import pytest

from backend.domain.events import ActivityObserved, CraneRecovered, WorkpieceRegistered
from backend.sites import default_site
from backend.store import EventStore
from backend.store.tokens import TokenRegistry, open_token_registry
from tests.support.databases import sqlite_only
from tests.support.live_backend import LiveBackend, wait_until
from workers.loads import BackendLoads

SITE = default_site()
T0 = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)
YARD = (20_000.0, 8_000.0)


def at(seconds: float) -> datetime:
    return T0 + timedelta(seconds=seconds)


@pytest.fixture
def tokens(database_url: str) -> Iterator[TokenRegistry]:
    with open_token_registry(database_url) as registry:
        yield registry


@pytest.fixture
def backend(store: EventStore, tokens: TokenRegistry) -> Iterator[LiveBackend]:
    live = LiveBackend(store, tokens, SITE)
    live.start()
    yield live
    live.stop()


@sqlite_only
def test_the_backend_tells_ingest_what_a_crane_holds_and_an_operators_correction(
    store: EventStore, tokens: TokenRegistry, backend: LiveBackend
) -> None:
    loads = BackendLoads(backend.url, tokens.create("site-1", ["ingest"]).secret)
    store.append([WorkpieceRegistered(time=at(0), workpiece="WP1", x=YARD[0], y=YARD[1])])
    wait_until(lambda: loads.holding("crane-1", at(1)) is False, "crane-1 idle")
    grasp = ActivityObserved(
        time=at(10), crane="crane-1", activity="grasp", x=YARD[0], y=YARD[1], z=300
    )
    store.append([grasp])
    wait_until(lambda: loads.holding("crane-1", at(11), after=grasp.time) is True, "holding")
    # a grasp while holding fails; the operator finds the crane empty and says so
    store.append(
        [ActivityObserved(time=at(40), crane="crane-1", activity="grasp", x=4e4, y=1.5e4, z=0)]
    )
    wait_until(lambda: loads.holding("crane-1", at(41), after=at(40)) is None, "in Error")
    store.append([CraneRecovered(time=at(60), crane="crane-1", to="idle", by="operator")])
    wait_until(lambda: loads.holding("crane-1", at(61), after=at(40)) is False, "recovered")
    # a fact the backend has not folded yet (still in the worker's spool): it cannot tell
    assert loads.holding("crane-1", at(91), after=at(90)) is None


@sqlite_only
def test_a_backend_away_or_refusing_the_token_says_nothing_and_is_reported_once(
    tokens: TokenRegistry, backend: LiveBackend, caplog: pytest.LogCaptureFixture
) -> None:
    secret = tokens.create("reports", ["export"]).secret
    exporter = BackendLoads(backend.url, secret)
    with caplog.at_level(logging.WARNING, logger="workers.loads"):
        assert exporter.holding("crane-1", at(1)) is None
        assert exporter.holding("crane-1", at(2)) is None
    (refused,) = caplog.records
    assert "HTTP 403" in refused.getMessage()
    assert secret not in refused.getMessage()
    assert secret not in repr(exporter)

    # the backend away: one warning, and no question again within retry_after_s
    clock = [0.0]
    worker = BackendLoads(
        backend.url,
        tokens.create("site-1", ["ingest"]).secret,
        timeout_s=1.0,
        retry_after_s=30.0,
        clock=lambda: clock[0],
    )
    assert worker.holding("crane-1", at(1)) is False
    backend.stop()
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="workers.loads"):
        assert worker.holding("crane-1", at(2)) is None
        clock[0] = 31.0
        assert worker.holding("crane-1", at(3)) is None
    assert len(caplog.records) == 1
    assert "the pipeline's own belief decides" in caplog.records[0].getMessage()
    backend.start()
    clock[0] = 60.0
    assert worker.holding("crane-1", at(4)) is None  # asked nothing: the last try was at 31 s
    clock[0] = 61.5
    assert worker.holding("crane-1", at(5)) is False
