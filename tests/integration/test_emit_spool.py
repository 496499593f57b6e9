"""The emitter (workers/emit.py) against the real API under uvicorn, started and stopped at will.

A worker keeps perceiving while the backend is down: what it emits meanwhile waits in its spool
folder and goes out once the backend is back. The store must end up with every fact and every
position exactly once, however the outage falls between batches. Waits poll a condition with a
deadline; nothing here sleeps for a fixed time and then asserts.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest

from backend.api.evidence import MAX_EVIDENCE_ITEMS as API_MAX_EVIDENCE_ITEMS
from backend.api.ingest import MAX_BATCH_ITEMS as API_MAX_BATCH_ITEMS
from backend.domain.events import ActivityObserved, CranePosition
from backend.sites import default_site
from backend.store import EventStore, open_store
from backend.store.evidence import evidence_beside
from backend.store.migrate import upgrade
from backend.store.tokens import TokenRegistry, open_token_registry
from tests.support.live_backend import LiveBackend, wait_until
from workers.emit import MAX_BATCH_ITEMS, MAX_EVIDENCE_ITEMS, Emitter
from workers.evidence import evidence_json, keyframes

T0 = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)
SITE = default_site()


def observed(second: int) -> ActivityObserved:
    crane = "crane-1" if second % 2 else "crane-2"
    return ActivityObserved(
        time=T0 + timedelta(seconds=second), crane=crane, activity="none", x=1.0, y=2.0, z=0.0
    )


def position(second: int) -> CranePosition:
    return CranePosition(
        time=T0 + timedelta(seconds=second), crane="crane-1", x=100.0 * second, y=2.0, z=3.0
    )


@pytest.fixture
def store(tmp_path: Path) -> Iterator[EventStore]:
    url = f"sqlite:///{tmp_path}/events.db"
    upgrade(url)
    with open_store(url) as opened:
        yield opened


@pytest.fixture
def tokens(store: EventStore, tmp_path: Path) -> Iterator[TokenRegistry]:
    with open_token_registry(f"sqlite:///{tmp_path}/events.db") as registry:
        yield registry


@pytest.fixture
def secret(tokens: TokenRegistry) -> str:
    return tokens.create("site-1-perception", ["ingest"]).secret


@pytest.fixture
def backend(store: EventStore, tokens: TokenRegistry) -> Iterator[LiveBackend]:
    live = LiveBackend(store, tokens, SITE)
    yield live
    live.stop()


def make_emitter(backend: LiveBackend, secret: str, spool: Path, batch_size: int) -> Emitter:
    return Emitter(
        backend.url,
        secret,
        spool,
        batch_size=batch_size,
        flush_interval_s=0.05,
        timeout_s=5.0,
        backoff_initial_s=0.02,
        backoff_max_s=0.2,
    )


def drained(emitter: Emitter) -> bool:
    """Let the emitter resend what is due (after its back-off); whether its spool is empty."""
    emitter.flush_if_due()
    return emitter.pending == 0


def spooled_items(spool: Path) -> int:
    return sum(
        len(next(iter(json.loads(path.read_bytes()).values()))) for path in spool.glob("*.json")
    )


def assert_stored_exactly_once(
    store: EventStore, facts: list[ActivityObserved], positions: list[CranePosition]
) -> None:
    logged = [fact.event_id for fact in store.read()]
    assert len(logged) == len(set(logged)) == len(facts)
    assert set(logged) == {fact.event_id for fact in facts}
    assert store.read_positions("crane-1") == positions


def test_what_is_emitted_while_the_backend_is_down_is_spooled_then_delivered_once(
    backend: LiveBackend, store: EventStore, secret: str, tmp_path: Path
) -> None:
    spool = tmp_path / "spool"
    facts = [observed(s) for s in range(25)]
    positions = [position(s) for s in range(30)]
    emitter = make_emitter(backend, secret, spool, batch_size=10)

    for index in range(30):
        if index < len(facts):
            emitter.emit_fact(facts[index])
        emitter.emit_position(positions[index])
    emitter.flush()

    assert emitter.pending >= 6  # 25 facts and 30 positions, 10 at most a file
    assert spooled_items(spool) == 55
    assert store.head() == 0

    backend.start()
    wait_until(lambda: drained(emitter), "the spool resent")

    assert_stored_exactly_once(store, facts, positions)
    assert list(spool.glob("*.json")) == []
    assert list((spool / "rejected").iterdir()) == []
    emitter.close()


def test_a_backend_stopped_mid_stream_and_restarted_loses_and_doubles_nothing(
    backend: LiveBackend, store: EventStore, secret: str, tmp_path: Path
) -> None:
    spool = tmp_path / "spool"
    facts = [observed(s) for s in range(300)]
    positions = [position(s) for s in range(300)]
    backend.start()
    emitter = make_emitter(backend, secret, spool, batch_size=7)
    stop = threading.Event()
    sender = threading.Thread(target=emitter.run, args=(stop, 0.005), name="emitter")
    sender.start()
    try:
        for second in range(300):
            emitter.emit_fact(facts[second])
            emitter.emit_position(positions[second])
            if second == 100:
                wait_until(lambda: store.head() > 0, "the first batches delivered")
                backend.stop()
            if second == 200:
                wait_until(lambda: emitter.pending > 0, "batches spooled while down")
                backend.start()
    finally:
        stop.set()
        sender.join(timeout=15)
    assert emitter.close().pending == 0  # the last try, with the backend up again

    assert_stored_exactly_once(store, facts, positions)
    assert emitter.rejected == []


def test_a_restarted_worker_resends_the_spool_its_predecessor_left(
    backend: LiveBackend, store: EventStore, secret: str, tmp_path: Path
) -> None:
    spool = tmp_path / "spool"
    facts = [observed(s) for s in range(12)]
    first = make_emitter(backend, secret, spool, batch_size=5)
    for fact in facts[:8]:
        first.emit_fact(fact)
    first.close()  # the backend is down: everything stays in the spool
    assert spooled_items(spool) == 8

    backend.start()
    second = make_emitter(backend, secret, spool, batch_size=5)
    for fact in facts[8:]:
        second.emit_fact(fact)
    second.close()

    assert [fact.event_id for fact in store.read()] == [fact.event_id for fact in facts]
    assert list(spool.glob("*.json")) == []


def test_keyframes_wait_in_the_spool_in_small_batches_and_are_stored_once(
    backend: LiveBackend, store: EventStore, secret: str, tmp_path: Path
) -> None:
    spool = tmp_path / "spool"
    emitter = make_emitter(backend, secret, spool, batch_size=100)
    (crop,) = keyframes({"c1": [(T0, np.full((16, 16, 3), 90, np.uint8))]}, {}, T0, T0)
    for k in range(MAX_EVIDENCE_ITEMS + 4):
        emitter.emit_evidence(evidence_json(f"ev-{k}", crop))
        emitter.emit_evidence(evidence_json(f"ev-{k}", crop))  # a resend: stored once
    emitter.flush()

    assert sorted(p.name.split(".")[1] for p in spool.glob("*.json")) == ["evidence"] * 3
    backend.start()
    wait_until(lambda: drained(emitter), "the spool resent")

    evidence = evidence_beside(store)
    for k in range(MAX_EVIDENCE_ITEMS + 4):
        stored = evidence.get(f"ev-{k}", "c1", "crop")
        assert stored is not None
        assert stored.jpeg == crop.jpeg
    assert list((spool / "rejected").iterdir()) == []
    emitter.close()


def test_the_emitter_and_the_api_agree_on_the_batch_limit() -> None:
    assert MAX_BATCH_ITEMS == API_MAX_BATCH_ITEMS
    assert MAX_EVIDENCE_ITEMS <= API_MAX_EVIDENCE_ITEMS


def test_the_emitter_imports_only_the_shared_domain() -> None:
    probe = (
        "import sys, workers.emit; "
        "print(sorted(m for m in sys.modules if m.startswith(('backend.api', 'backend.store'))))"
    )
    result = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=60
    )

    assert result.stdout.strip() == "[]"
