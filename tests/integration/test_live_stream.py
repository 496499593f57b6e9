"""The live stream over a real server: a wall screen connected to ``GET /api/live``.

The API runs under uvicorn on a loopback port (tests/support/live_backend.py); the screen is an
httpx client reading the Server-Sent Events as they come. Every wait has a deadline (the
client's read timeout or a monotonic clock); nothing sleeps.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from typing import Any

import httpx2
import pytest

from backend.domain.events import ActivityObserved, CranePosition, WorkpieceRegistered
from backend.sites import default_site
from backend.store.base import EventStore
from backend.store.users import open_user_registry
from tests.support.accounts import FAST_ARGON2, PASSWORD
from tests.support.databases import sqlite_only
from tests.support.live_backend import LiveBackend

SITE = default_site()
T0 = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)
FURNACE_1 = (6_000.0, 20_000.0)


def at(seconds: float) -> datetime:
    return T0 + timedelta(seconds=seconds)


def registered(number: int) -> WorkpieceRegistered:
    return WorkpieceRegistered(
        time=at(number), workpiece=f"WP{number}", x=FURNACE_1[0] + number, y=FURNACE_1[1]
    )


@dataclass
class Message:
    event: str | None = None
    id: str | None = None
    data: Any = None
    comments: list[str] = field(default_factory=list)


class Screen:
    """One connection to the stream, read message by message."""

    def __init__(self, response: httpx2.Response) -> None:
        self.response = response
        self._lines = response.iter_lines()

    def next(self) -> Message:
        """The next message or comment (blocks up to the client's read timeout)."""
        message = Message()
        for line in self._lines:
            if line == "":
                if message.event or message.comments:
                    return message
                message = Message()  # a lone field such as ``retry:``
                continue
            name, _, value = line.partition(":")
            value = value.removeprefix(" ")
            if name == "":
                message.comments.append(value)
            elif name == "event":
                message.event = value
            elif name == "id":
                message.id = value
            elif name == "data":
                message.data = json.loads(value)
        raise AssertionError("the stream ended")

    def rest(self) -> list[str]:
        """Every line until the server ends the stream."""
        return list(self._lines)

    def next_event(self, kind: str) -> Message:
        while True:
            message = self.next()
            if message.event == kind:
                return message


@pytest.fixture
def backend(store: EventStore, database_url: str) -> Iterator[LiveBackend]:
    with open_user_registry(database_url, hasher=FAST_ARGON2) as users:
        users.add("wall-screen", "viewer", PASSWORD)
        backend = LiveBackend(store, None, SITE, users=users)
        backend.start()
        try:
            yield backend
        finally:
            backend.stop()


@pytest.fixture
def browser(backend: LiveBackend) -> Iterator[httpx2.Client]:
    with httpx2.Client(base_url=backend.url, timeout=httpx2.Timeout(5.0)) as client:
        answer = client.post("/api/session", json={"username": "wall-screen", "password": PASSWORD})
        assert answer.status_code == 200, answer.text
        yield client


@contextmanager
def watching(browser: httpx2.Client, **kwargs: Any) -> Iterator[Screen]:
    with browser.stream("GET", "/api/live", **kwargs) as response:
        assert response.status_code == 200
        assert response.headers["content-type"].startswith("text/event-stream")
        yield Screen(response)


def test_a_screen_sees_an_appended_fact_within_a_second(
    browser: httpx2.Client, store: EventStore
) -> None:
    store.append([registered(1)])
    with watching(browser) as screen:
        # Connected (the answer's headers are in): the stream starts at the head, 1.
        store.append([registered(2)])
        appended = time.monotonic()

        message = screen.next_event("state")

        assert time.monotonic() - appended < 1.0
    assert message.id == "2"
    assert message.data["fact"]["workpiece"] == "WP2"
    assert [event["type"] for event in message.data["derived"]] == ["Incoming"]
    assert message.data["workpieces"]["WP2"]["state"] == "Placed"
    assert message.data["workpieces"]["WP2"]["region"] == "furnace-1"


def test_a_grasp_carries_the_new_state_of_its_crane_and_workpiece(
    browser: httpx2.Client, store: EventStore
) -> None:
    store.append([registered(1)])
    with watching(browser, params={"after": 1}) as screen:
        x, y = FURNACE_1[0] + 1, FURNACE_1[1]
        store.append(
            [ActivityObserved(time=at(10), crane="crane-1", activity="grasp", x=x, y=y, z=0.0)]
        )
        message = screen.next_event("state")

    assert [event["type"] for event in message.data["derived"]] == ["Grasp"]
    assert message.data["cranes"]["crane-1"]["state"] == "Holding"
    assert message.data["workpieces"]["WP1"] == {
        "state": "Carried",
        "crane": "crane-1",
        "x": x,
        "y": y,
        "z": 0.0,
        "region": "furnace-1",
    }


def test_a_reconnect_with_last_event_id_replays_exactly_what_was_missed(
    browser: httpx2.Client, store: EventStore
) -> None:
    store.append([registered(n) for n in range(1, 9)])
    with watching(browser, params={"after": 0}) as screen:
        first = [screen.next_event("state").id for _ in range(5)]
    assert first == ["1", "2", "3", "4", "5"]
    store.append([registered(9), registered(10)])

    with watching(browser, headers={"Last-Event-ID": "5"}, params={"after": 0}) as screen:
        missed = [screen.next_event("state").id for _ in range(5)]
        store.append([registered(11)])
        live = screen.next_event("state").id

    assert missed == ["6", "7", "8", "9", "10"]
    assert live == "11"


def test_a_quiet_stream_sends_heartbeats(backend: LiveBackend, browser: httpx2.Client) -> None:
    assert backend.app is not None
    backend.app.state.live.heartbeat_s = 0.2
    with watching(browser) as screen:
        message = screen.next()

    assert message.comments == ["heartbeat"]


def test_telemetry_arrives_throttled_with_the_cursor_as_its_id(
    browser: httpx2.Client, store: EventStore
) -> None:
    store.append([registered(1)])
    with watching(browser) as screen:
        now = datetime.now(UTC).replace(microsecond=0)
        burst = [
            CranePosition(
                time=now + timedelta(milliseconds=100 * i),
                crane="crane-1",
                x=1_000.0 + i,
                y=2_000.0,
                z=3_000.0,
                quality="single_view",
            )
            for i in range(5)
        ]
        store.append_positions(burst)
        message = screen.next_event("telemetry")

    assert message.id == "1"
    assert message.data["crane"] == "crane-1"
    # Five positions within half a second: one message, the newest of them.
    assert message.data["x"] == 1_004.0
    assert (message.data["quality"], message.data["state"]) == ("single_view", "Idle")


@sqlite_only
def test_a_bad_last_event_id_is_refused_naming_it(browser: httpx2.Client) -> None:
    answer = browser.get("/api/live", headers={"Last-Event-ID": "yesterday"})

    assert answer.status_code == 422
    assert "Last-Event-ID" in answer.text


@sqlite_only
def test_a_cursor_beyond_the_head_is_refused(browser: httpx2.Client) -> None:
    answer = browser.get("/api/live", params={"after": 99})

    assert answer.status_code == 409  # a position nobody was sent: it conflicts with the log
    assert "after: position 99 is beyond the log's head" in answer.text


@sqlite_only
def test_shutting_the_server_down_ends_open_streams(
    backend: LiveBackend, browser: httpx2.Client
) -> None:
    with watching(browser) as screen:
        started = time.monotonic()
        backend.stop()  # asserts that uvicorn stopped
        rest = screen.rest()

    assert ": heartbeat" not in rest  # it ended at once, not after a heartbeat

    assert time.monotonic() - started < 5.0
