"""The emitter's batching, spooling and answers, against a scripted backend and a stepped clock.

The transport is the seam (like httpx's ``MockTransport``): ``ScriptedBackend`` records every
POST and answers what the test says; the clock only moves when the test moves it. The spool is
a real folder. tests/integration/test_emit_spool.py does the same over a real server.
"""

from __future__ import annotations

import itertools
import json
import logging
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest

from backend.domain.events import ActivityObserved, CranePosition
from workers.emit import (
    BackendUnreachable,
    Emitter,
    HttpAnswer,
    SpoolBusy,
)

T0 = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)
TOKEN = "ftk_unit-test-secret-that-must-never-be-logged"
BASE = "http://backend.test:8000"


def observed(second: int, crane: str = "crane-1") -> ActivityObserved:
    return ActivityObserved(
        time=T0 + timedelta(seconds=second), crane=crane, activity="grasp", x=1.0, y=2.0, z=0.0
    )


def position(second: int) -> CranePosition:
    return CranePosition(time=T0 + timedelta(seconds=second), crane="crane-1", x=1, y=2, z=3)


@dataclass
class Posted:
    url: str
    body: dict[str, Any]
    headers: dict[str, str]
    timeout_s: float

    @property
    def items(self) -> list[dict[str, Any]]:
        values = next(iter(self.body.values()))
        assert isinstance(values, list)
        return values


class ScriptedBackend:
    """Records each POST; answers from ``script`` first, then 200 with the batch's counts."""

    def __init__(self) -> None:
        self.requests: list[Posted] = []
        self.script: list[HttpAnswer | BackendUnreachable] = []
        self.down = False

    def __call__(
        self, url: str, body: bytes, headers: Mapping[str, str], timeout_s: float
    ) -> HttpAnswer:
        posted = Posted(url, json.loads(body), dict(headers), timeout_s)
        self.requests.append(posted)
        if self.down:
            raise BackendUnreachable(f"POST {url}: [Errno 111] Connection refused")
        if self.script:
            answer = self.script.pop(0)
            if isinstance(answer, BackendUnreachable):
                raise answer
            return answer
        counts = {"appended": len(posted.items), "duplicates": 0}
        return HttpAnswer(200, json.dumps(counts).encode())

    def sent_seconds(self) -> list[int]:
        """The second (after T0) of every item posted, in order: which facts went out."""
        return [
            int((datetime.fromisoformat(item["time"]) - T0).total_seconds())
            for request in self.requests
            for item in request.items
        ]


class SteppedClock:
    def __init__(self) -> None:
        self.now = 1_000.0

    def __call__(self) -> float:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += seconds


@pytest.fixture
def backend() -> ScriptedBackend:
    return ScriptedBackend()


@pytest.fixture
def clock() -> SteppedClock:
    return SteppedClock()


@pytest.fixture
def spool(tmp_path: Path) -> Path:
    return tmp_path / "spool"


def make_emitter(
    backend: ScriptedBackend, clock: SteppedClock, spool: Path, batch_size: int = 2
) -> Emitter:
    return Emitter(
        BASE,
        TOKEN,
        spool,
        batch_size=batch_size,
        flush_interval_s=5.0,
        timeout_s=3.0,
        backoff_initial_s=1.0,
        backoff_max_s=4.0,
        transport=backend,
        clock=clock,
    )


@pytest.fixture
def emitter(backend: ScriptedBackend, clock: SteppedClock, spool: Path) -> Iterator[Emitter]:
    made = make_emitter(backend, clock, spool)
    yield made
    made.close()


def spooled(spool: Path) -> list[str]:
    return sorted(path.name for path in spool.glob("*.json"))


# -- batching ---------------------------------------------------------------------------------


def test_facts_go_out_in_batches_of_batch_size_in_their_interchange_form(
    emitter: Emitter, backend: ScriptedBackend
) -> None:
    facts = [observed(s) for s in range(5)]

    for fact in facts:
        emitter.emit_fact(fact)
    assert len(backend.requests) == 2  # two full batches went at once; one fact waits
    report = emitter.flush()

    assert [len(r.items) for r in backend.requests] == [2, 2, 1]
    assert [item for r in backend.requests for item in r.items] == [f.to_json() for f in facts]
    first = backend.requests[0]
    assert first.url == f"{BASE}/api/ingest/facts"
    assert first.headers["Authorization"] == f"Bearer {TOKEN}"
    assert first.timeout_s == 3.0
    assert (report.delivered, report.appended, report.pending) == (1, 1, 0)


def test_positions_go_to_the_telemetry_endpoint_in_batches_of_their_own(
    emitter: Emitter, backend: ScriptedBackend
) -> None:
    emitter.emit_position(position(0))
    emitter.emit_fact(observed(0))
    emitter.emit_position(position(1))

    # The full telemetry batch is due, and a flush takes the fact waiting beside it along.
    assert [(r.url, r.body) for r in backend.requests] == [
        (f"{BASE}/api/ingest/facts", {"facts": [observed(0).to_json()]}),
        (
            f"{BASE}/api/ingest/telemetry",
            {"positions": [position(0).to_json(), position(1).to_json()]},
        ),
    ]


def test_a_partial_batch_goes_once_its_oldest_item_has_waited_the_flush_interval(
    emitter: Emitter, backend: ScriptedBackend, clock: SteppedClock
) -> None:
    emitter.emit_fact(observed(0))
    clock.advance(4.9)
    assert emitter.flush_if_due() is None
    assert backend.requests == []

    clock.advance(0.1)
    emitter.emit_fact(observed(1))

    assert backend.sent_seconds() == [0, 1]


def test_batch_size_must_fit_what_the_backend_takes(
    backend: ScriptedBackend, clock: SteppedClock, spool: Path
) -> None:
    for size in (0, 5_001):
        with pytest.raises(ValueError, match="batch_size"):
            make_emitter(backend, clock, spool, batch_size=size)


# -- the backend down -------------------------------------------------------------------------


def test_while_the_backend_is_down_batches_are_spooled_then_resent_in_order(
    emitter: Emitter, backend: ScriptedBackend, clock: SteppedClock, spool: Path
) -> None:
    backend.down = True
    for second in range(6):
        emitter.emit_fact(observed(second))

    # One try, then back-off: the next two batches were spooled without a try.
    assert len(backend.requests) == 1
    assert spooled(spool) == [
        "000000000001.facts.json",
        "000000000002.facts.json",
        "000000000003.facts.json",
    ]

    backend.down = False
    backend.requests.clear()
    assert emitter.flush_if_due() is None  # still backing off
    clock.advance(1.0)
    report = emitter.flush_if_due()

    assert report is not None
    assert (report.delivered, report.appended, report.pending) == (3, 6, 0)
    assert backend.sent_seconds() == [0, 1, 2, 3, 4, 5]
    assert spooled(spool) == []


def test_back_off_doubles_after_each_failure_up_to_its_maximum(
    emitter: Emitter, backend: ScriptedBackend, clock: SteppedClock
) -> None:
    backend.down = True
    emitter.emit_fact(observed(0))
    emitter.emit_fact(observed(1))
    tries_at = [clock.now]

    for _ in range(400):  # 40 s in steps of 0.1 s
        clock.advance(0.1)
        before = len(backend.requests)
        emitter.flush_if_due()
        if len(backend.requests) > before:
            tries_at.append(clock.now)

    gaps = [round(b - a, 1) for a, b in itertools.pairwise(tries_at)]
    assert gaps[:5] == [1.0, 2.0, 4.0, 4.0, 4.0]


@pytest.mark.parametrize("status", [500, 502, 503, 408, 429])
def test_a_server_error_or_throttling_keeps_the_batch_for_a_resend(
    emitter: Emitter, backend: ScriptedBackend, clock: SteppedClock, spool: Path, status: int
) -> None:
    backend.script = [HttpAnswer(status, b'{"detail": "the event store is unavailable"}')]

    emitter.emit_fact(observed(0))
    emitter.emit_fact(observed(1))
    assert spooled(spool) == ["000000000001.facts.json"]

    clock.advance(1.0)
    emitter.flush()

    assert spooled(spool) == []
    assert backend.sent_seconds() == [0, 1, 0, 1]


def test_close_tries_once_more_despite_the_back_off_and_keeps_what_fails(
    backend: ScriptedBackend, clock: SteppedClock, spool: Path
) -> None:
    emitter = make_emitter(backend, clock, spool)
    backend.down = True
    emitter.emit_fact(observed(0))
    emitter.emit_fact(observed(1))
    emitter.emit_fact(observed(2))

    report = emitter.close()

    assert len(backend.requests) == 2
    assert report.pending == 2
    assert spooled(spool) == ["000000000001.facts.json", "000000000002.facts.json"]


# -- answers that refuse the batch ------------------------------------------------------------


@pytest.mark.parametrize("status", [400, 404, 413, 422])
def test_a_refused_batch_is_set_aside_with_its_reason_and_never_sent_again(
    emitter: Emitter, backend: ScriptedBackend, spool: Path, status: int
) -> None:
    detail = [{"loc": ["body", "facts", 0, "x"], "msg": "Field required", "type": "missing"}]
    backend.script = [HttpAnswer(status, json.dumps({"detail": detail}).encode())]

    emitter.emit_fact(observed(0))
    emitter.emit_fact(observed(1))
    emitter.emit_fact(observed(2))
    emitter.emit_fact(observed(3))
    emitter.flush()
    emitter.flush()

    assert backend.sent_seconds() == [0, 1, 2, 3]  # the next batch still went, once
    assert spooled(spool) == []
    rejected = spool / "rejected" / "000000000001.facts.json"
    assert json.loads(rejected.read_bytes())["facts"] == [
        observed(0).to_json(),
        observed(1).to_json(),
    ]
    reason = json.loads((spool / "rejected" / "000000000001.facts.reason.json").read_text())
    assert reason["status"] == status
    assert "Field required" in reason["detail"]
    assert [r.path for r in emitter.rejected] == [rejected]


@pytest.mark.parametrize("status", [401, 403])
def test_a_refused_token_keeps_the_data_spooled_until_the_token_works(
    emitter: Emitter,
    backend: ScriptedBackend,
    clock: SteppedClock,
    spool: Path,
    caplog: pytest.LogCaptureFixture,
    status: int,
) -> None:
    backend.script = [HttpAnswer(status, b'{"detail": "the API token is not valid"}')]

    with caplog.at_level(logging.ERROR, logger="workers.emit"):
        emitter.emit_fact(observed(0))
        emitter.emit_fact(observed(1))

    assert spooled(spool) == ["000000000001.facts.json"]
    assert emitter.rejected == []
    assert "refuses this worker's API token" in caplog.text
    clock.advance(1.0)
    assert emitter.flush().delivered == 1


def test_a_conflicting_event_id_sets_that_fact_aside_and_the_rest_goes_again(
    backend: ScriptedBackend, clock: SteppedClock, spool: Path
) -> None:
    emitter = make_emitter(backend, clock, spool, batch_size=3)
    facts = [observed(0), observed(1), observed(2)]
    conflict = {"detail": "event id is already used", "event_id": facts[1].event_id}
    backend.script = [HttpAnswer(409, json.dumps(conflict).encode())]

    for fact in facts:
        emitter.emit_fact(fact)

    assert backend.sent_seconds() == [0, 1, 2, 0, 2]
    assert spooled(spool) == []
    (rejection,) = emitter.rejected
    assert rejection.status == 409
    assert json.loads(rejection.path.read_bytes()) == {"facts": [facts[1].to_json()]}
    emitter.close()


def test_a_conflict_that_names_no_fact_of_the_batch_sets_the_whole_batch_aside(
    emitter: Emitter, backend: ScriptedBackend, spool: Path
) -> None:
    backend.script = [HttpAnswer(409, b'{"detail": "conflict", "event_id": "someone-else"}')]

    emitter.emit_fact(observed(0))
    emitter.emit_fact(observed(1))

    assert len(backend.requests) == 1
    assert [path.name for path in (spool / "rejected").glob("*.facts.json")] == [
        "000000000001.facts.json"
    ]


# -- the spool folder -------------------------------------------------------------------------


def test_the_spool_outlives_the_emitter_and_numbering_continues(
    backend: ScriptedBackend, clock: SteppedClock, spool: Path
) -> None:
    first = make_emitter(backend, clock, spool)
    backend.down = True
    for moment in range(4):
        first.emit_fact(observed(moment))
    first.close()
    assert spooled(spool) == ["000000000001.facts.json", "000000000002.facts.json"]

    backend.down = False
    backend.requests.clear()
    second = make_emitter(backend, clock, spool)
    second.emit_fact(observed(4))  # the spool is due at once: the old batches go first
    second.emit_fact(observed(5))
    second.close()

    assert backend.sent_seconds() == [0, 1, 2, 3, 4, 5]
    assert spooled(spool) == []


def test_one_spool_folder_serves_one_emitter_at_a_time(
    emitter: Emitter, backend: ScriptedBackend, clock: SteppedClock, spool: Path
) -> None:
    with pytest.raises(SpoolBusy, match="in use"):
        make_emitter(backend, clock, spool)


def test_a_torn_write_left_by_a_crash_is_discarded_on_opening(
    backend: ScriptedBackend, clock: SteppedClock, spool: Path
) -> None:
    spool.mkdir()
    (spool / ".000000000001.facts.json.tmp").write_bytes(b'{"facts": [{"ty')

    emitter = make_emitter(backend, clock, spool)
    emitter.flush()
    emitter.close()

    assert backend.requests == []
    assert list(spool.glob(".*.tmp")) == []


def test_the_token_never_appears_in_logs_or_in_the_emitters_repr(
    backend: ScriptedBackend,
    clock: SteppedClock,
    spool: Path,
    caplog: pytest.LogCaptureFixture,
) -> None:
    backend.script = [
        HttpAnswer(401, b'{"detail": "the API token is not valid"}'),
        HttpAnswer(422, b'{"detail": "bad"}'),
    ]
    with caplog.at_level(logging.DEBUG):
        emitter = make_emitter(backend, clock, spool)
        emitter.emit_fact(observed(0))
        emitter.emit_fact(observed(1))
        clock.advance(1.0)
        emitter.flush()
        backend.down = True
        emitter.emit_fact(observed(2))
        emitter.close()

    assert caplog.records
    assert TOKEN not in caplog.text
    assert TOKEN not in repr(emitter)


def test_a_closed_emitter_takes_and_sends_nothing_more(
    backend: ScriptedBackend, clock: SteppedClock, spool: Path
) -> None:
    emitter = make_emitter(backend, clock, spool)
    emitter.emit_fact(observed(0))
    assert emitter.close().delivered == 1

    assert emitter.close().delivered == 0  # closing twice is harmless
    with pytest.raises(RuntimeError, match="closed"):
        emitter.emit_fact(observed(1))
    with pytest.raises(RuntimeError, match="closed"):
        emitter.flush()
    assert len(backend.requests) == 1
