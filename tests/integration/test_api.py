"""The first API, on a real SQLite store fed by the scripted demo shift.

The shift is played fast (thousands of times real pace) into the store; the tests then ask the
API what a supervisor's map would ask, signed in as a viewer: is it healthy, where is
everything now, where was everything at a past instant, what is in the log. (Who may ask is
tests/integration/test_role_matrix.py's.)
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta

import pytest
from fastapi.testclient import TestClient

from backend.api.app import create_app
from backend.demo.feeder import DemoFeeder
from backend.demo.scenario import Emission, cycle
from backend.domain.events import CranePosition
from backend.domain.projection import fold
from backend.domain.timestamps import format_time
from backend.sites import default_site
from backend.store import open_store
from backend.store.base import EventStore
from backend.store.migrate import upgrade
from backend.store.users import open_user_registry
from tests.support.accounts import FAST_ARGON2, sign_in

SITE = default_site()
ORIGIN = datetime(2026, 12, 12, 6, 0, tzinfo=UTC)


# One fed store for the module: every test here only reads, and feeding takes seconds.
@pytest.fixture(scope="module")
def database_url(tmp_path_factory: pytest.TempPathFactory) -> str:
    url = f"sqlite:///{tmp_path_factory.mktemp('api') / 'api.db'}"
    upgrade(url)
    return url


@pytest.fixture(scope="module")
def store(database_url: str) -> Iterator[EventStore]:
    with open_store(database_url) as opened:
        yield opened


@pytest.fixture(scope="module")
def timeline() -> list[Emission]:
    return cycle(1, ORIGIN)


@pytest.fixture(scope="module")
def client(database_url: str, store: EventStore, timeline: list[Emission]) -> Iterator[TestClient]:
    """A supervisor's browser, signed in as a viewer."""
    with open_user_registry(database_url, hasher=FAST_ARGON2) as users:
        users.add("supervisor", "viewer", "a supervisor's password")
        app = create_app(store, SITE, snapshot_every=50, users=users)
        with TestClient(app) as client:
            sign_in(client, "supervisor", "a supervisor's password")
            feeder = DemoFeeder(store, speed=100_000, clock=lambda: ORIGIN, cycles=1)
            feeder.run(threading.Event())
            wait_until_folded(client)
            yield client


def wait_until_folded(client: TestClient, deadline_s: float = 10.0) -> None:
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        health = client.get("/api/health").json()
        if health["folded"] == health["head"] > 0:
            return
        time.sleep(0.01)
    raise AssertionError(f"the live projection did not catch up: {health}")


def at(seconds: float) -> str:
    return format_time(ORIGIN + timedelta(seconds=seconds))


def test_health_reports_the_store_and_how_far_the_projection_is(client: TestClient) -> None:
    health = client.get("/api/health").json()
    assert health["status"] == "ok"
    assert health["store"] == "sqlite"
    assert health["folded"] == health["head"]


def test_the_live_state_is_the_fold_of_the_whole_log(
    client: TestClient, timeline: list[Emission]
) -> None:
    facts = sorted((e.fact for e in timeline if not e.telemetry), key=lambda f: f.time)
    expected = fold(facts, SITE).state
    live = client.get("/api/state").json()
    assert live["live"] is True
    assert {w: p["state"] for w, p in live["workpieces"].items()} == {
        w: p.status for w, p in expected.workpieces.items()
    }
    assert all(p["state"] == "Terminated" for p in live["workpieces"].values())


def test_time_travel_shows_where_wp11_rested_in_furnace_1(
    client: TestClient, timeline: list[Emission]
) -> None:
    facts = sorted((e.fact for e in timeline if not e.telemetry), key=lambda f: f.time)
    derived = fold(facts, SITE).derived
    released = next(e for e in derived if e.type == "Release" and e.workpiece == "WP11")
    taken_again = next(
        e for e in derived if e.type == "Grasp" and e.workpiece == "WP11" and e.time > released.time
    )
    middle = released.time + (taken_again.time - released.time) / 2
    past = client.get("/api/state", params={"at": format_time(middle)}).json()
    assert past["live"] is False
    assert past["at"] == format_time(middle)
    wp11 = past["workpieces"]["WP11"]
    assert (wp11["state"], wp11["region"], wp11["crane"]) == ("Placed", "furnace-1", None)
    assert past["workpieces"]["WP12"]["state"] == "Terminated"
    assert "WP21" not in past["workpieces"]


def test_a_carried_workpiece_moves_with_its_crane_between_events(
    client: TestClient, timeline: list[Emission]
) -> None:
    facts = sorted((e.fact for e in timeline if not e.telemetry), key=lambda f: f.time)
    grasp = next(
        e for e in fold(facts, SITE).derived if e.type == "Grasp" and e.workpiece == "WP11"
    )
    carrying = [
        e.fact
        for e in timeline
        if isinstance(e.fact, CranePosition)
        and e.fact.crane == "crane-1"
        and grasp.time < e.fact.time < grasp.time + timedelta(seconds=60)
    ]
    first = carrying[0]
    moved = next(p for p in reversed(carrying) if (p.x, p.y) != (first.x, first.y))
    seen = []
    for position in (first, moved):
        state = client.get("/api/state", params={"at": format_time(position.time)}).json()
        wp11 = state["workpieces"]["WP11"]
        assert (wp11["state"], wp11["crane"]) == ("Carried", "crane-1")
        assert (wp11["x"], wp11["y"]) == (position.x, position.y)
        seen.append((wp11["x"], wp11["y"]))
    assert seen[0] != seen[1]


def test_the_event_log_pages_by_position(client: TestClient, timeline: list[Emission]) -> None:
    recorded = [e.fact for e in timeline if not e.telemetry]
    after, pages, seen = 0, 0, []
    while True:
        page = client.get("/api/events", params={"after": after, "limit": 7}).json()
        if not page["events"]:
            break
        seen.extend(page["events"])
        after = page["next_after"]
        pages += 1
    assert [e["position"] for e in seen] == list(range(1, len(recorded) + 1))
    assert [e["fact"]["type"] for e in seen] == [f.type for f in recorded]
    assert pages == -(-len(recorded) // 7)


@pytest.mark.parametrize(
    ("params", "field"),
    [({"at": "yesterday"}, "at"), ({"at": "2026-12-12T06:00:00"}, "at")],
    ids=["not-a-time", "no-offset"],
)
def test_a_bad_instant_is_refused_naming_the_parameter(
    client: TestClient, params: dict[str, str], field: str
) -> None:
    answer = client.get("/api/state", params=params)
    assert answer.status_code == 422
    assert field in answer.text


def test_a_bad_page_request_is_refused(client: TestClient) -> None:
    assert client.get("/api/events", params={"after": -1}).status_code == 422
    assert client.get("/api/events", params={"limit": 0}).status_code == 422


def test_the_api_describes_itself_without_pages_that_load_from_the_internet(
    client: TestClient,
) -> None:
    schema = client.get("/openapi.json").json()
    assert {"/api/health", "/api/state", "/api/events", "/api/session"} <= set(schema["paths"])
    assert client.get("/docs").status_code == 404
