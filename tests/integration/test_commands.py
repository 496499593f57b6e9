"""Operators' commands and recovery suggestions (backend/api/commands.py) over a real store, on
SQLite and on PostgreSQL.

An operator, signed in by cookie, registers and dispatches workpieces, fails and recovers
cranes. What they may rely on: each command is recorded as a fact naming them and their reason,
at the server's time; it is refused with 409 if the state it was decided on has changed since
(with what changed) or if the FSM refuses it; of two operators recovering one crane at once,
exactly one succeeds, even through two app instances (two processes) on one database. A crane
in Error comes with ranked suggestions, each one a body ``/recover`` takes as is.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from backend.api.app import create_app
from backend.api.csrf import CSRF_HEADER
from backend.domain.events import ActivityObserved, CraneFailed, WorkpieceRegistered
from backend.domain.timestamps import format_time
from backend.sites import default_site
from backend.store import EventStore, open_store
from backend.store.users import UserRegistry, open_user_registry
from tests.support.accounts import FAST_ARGON2, PASSWORD, ShopClock, sign_in
from tests.support.databases import sqlite_only

SITE = default_site()
T0 = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)
NOW = T0 + timedelta(hours=1)
"""The server's clock while a test runs: after every fact the tests append."""
Json = dict[str, Any]
DEADLINE_S = 30.0


def at(seconds: float) -> datetime:
    return T0 + timedelta(seconds=seconds)


@pytest.fixture
def users(database_url: str) -> Iterator[UserRegistry]:
    """Two operators on shift and a supervisor who only watches."""
    with open_user_registry(database_url, hasher=FAST_ARGON2) as registry:
        registry.add("olga", "operator", PASSWORD)
        registry.add("omar", "operator", PASSWORD)
        registry.add("vera", "viewer", PASSWORD)
        yield registry


@pytest.fixture
def app(store: EventStore, users: UserRegistry) -> FastAPI:
    return create_app(store, SITE, users=users, clock=ShopClock(NOW))


@pytest.fixture
def client(app: FastAPI) -> Iterator[TestClient]:
    with TestClient(app) as client:
        yield client


@pytest.fixture
def olga(client: TestClient) -> dict[str, str]:
    """Operator olga's CSRF header (her session cookie is in ``client``)."""
    return sign_in(client, "olga")


def seed(store: EventStore, *facts: Any) -> int:
    """Facts that happened before the test's commands; returns the head."""
    return store.append(list(facts)).head


def wp(name: str, x: float = 20_000.0, y: float = 8_000.0, seconds: float = 0.0) -> Any:
    return WorkpieceRegistered(time=at(seconds), workpiece=name, x=x, y=y)


def grasp(seconds: float, x: float, crane: str = "crane-1", confidence: float = 0.9) -> Any:
    return ActivityObserved(
        time=at(seconds), crane=crane, activity="grasp", x=x, y=8_000.0, z=7_000.0,
        confidence=confidence,
    )  # fmt: skip


def crane_1_failed(store: EventStore) -> int:
    """crane-1 in Error: it grasped 1 200 mm from WP14, farther than delta. Returns the head."""
    return seed(store, wp("WP14"), wp("WP15", x=40_000.0), grasp(10, 21_200.0))


def post(client: TestClient, headers: dict[str, str], command: str, body: Json) -> Any:
    return client.post(f"/api/commands/{command}", json=body, headers=headers)


def state(client: TestClient) -> Json:
    answer: Json = client.get("/api/state").json()
    return answer


def wait_folded(client: TestClient, position: int) -> None:
    end = time.monotonic() + DEADLINE_S
    while state(client)["position"] < position:
        assert time.monotonic() < end, "the live projection did not catch up"
        time.sleep(0.01)


# -- each command, as an operator sends it ----------------------------------------------------


def test_registering_records_who_why_and_when_and_the_state_shows_the_workpiece(
    client: TestClient, olga: dict[str, str], store: EventStore
) -> None:
    body = {"workpiece": "WP1", "x": 5_000.0, "y": 3_000.0, "reason": "arrived by truck"}

    answer = post(client, olga, "register", {**body, "based_on": 0})

    assert answer.status_code == 201, answer.text
    recorded = answer.json()
    assert recorded["position"] == 1
    fact = recorded["fact"]
    assert {k: fact[k] for k in ("type", "workpiece", "x", "y", "by", "reason", "time")} == {
        "type": "WorkpieceRegistered", "workpiece": "WP1", "x": 5_000.0, "y": 3_000.0,
        "by": "olga", "reason": "arrived by truck", "time": format_time(NOW),
    }  # fmt: skip
    assert [(e["type"], e["workpiece"]) for e in recorded["derived"]] == [("Incoming", "WP1")]
    (logged,) = store.read()
    assert isinstance(logged, WorkpieceRegistered)
    assert (logged.by, logged.reason, logged.time) == ("olga", "arrived by truck", NOW)
    wait_folded(client, 1)
    assert state(client)["workpieces"]["WP1"]["state"] == "Placed"


def test_dispatching_terminates_the_workpiece(
    client: TestClient, olga: dict[str, str], store: EventStore
) -> None:
    head = seed(store, wp("WP1"))

    answer = post(
        client, olga, "dispatch", {"workpiece": "WP1", "reason": "to customer", "based_on": head}
    )

    assert answer.status_code == 201, answer.text
    assert answer.json()["fact"]["by"] == "olga"
    assert [e["type"] for e in answer.json()["derived"]] == ["Outgoing"]


def test_failing_a_crane_puts_it_in_error_with_the_operators_reason(
    client: TestClient, olga: dict[str, str]
) -> None:
    answer = post(
        client, olga, "fail", {"crane": "crane-2", "reason": "hook swinging", "based_on": 0}
    )

    assert answer.status_code == 201, answer.text
    (fail,) = answer.json()["derived"]
    assert (fail["type"], fail["crane"], fail["reason"]) == ("Fail", "crane-2", "hook swinging")
    wait_folded(client, answer.json()["position"])
    assert state(client)["cranes"]["crane-2"]["state"] == "Error"


def test_recovering_to_holding_couples_the_named_workpiece(
    client: TestClient, olga: dict[str, str], store: EventStore
) -> None:
    head = crane_1_failed(store)
    body = {"crane": "crane-1", "to": "holding", "workpiece": "WP14", "reason": "saw it lift WP14"}

    answer = post(client, olga, "recover", {**body, "based_on": head})

    assert answer.status_code == 201, answer.text
    assert [(e["type"], e["workpiece"]) for e in answer.json()["derived"]] == [
        ("RecoverHolding", "WP14")
    ]
    wait_folded(client, answer.json()["position"])
    crane = state(client)["cranes"]["crane-1"]
    assert (crane["state"], crane["workpiece"]) == ("Holding", "WP14")
    assert state(client)["workpieces"]["WP14"]["crane"] == "crane-1"


def test_recovering_to_idle_puts_the_held_workpiece_where_the_operator_says(
    client: TestClient, olga: dict[str, str], store: EventStore
) -> None:
    head = seed(
        store,
        wp("WP5", x=10_000.0),
        grasp(5, 10_000.0),
        CraneFailed(time=at(10), crane="crane-1", reason="dropped it?"),
    )
    body = {
        "crane": "crane-1",
        "to": "idle",
        "x": 12_000.0,
        "y": 9_000.0,
        "reason": "it is on the floor",
    }

    answer = post(client, olga, "recover", {**body, "based_on": head})

    assert answer.status_code == 201, answer.text
    (event,) = answer.json()["derived"]
    assert (event["type"], event["workpiece"], event["x"], event["y"]) == (
        "RecoverIdle", "WP5", 12_000.0, 9_000.0,
    )  # fmt: skip


def test_the_live_state_says_which_log_position_it_shows(
    client: TestClient, store: EventStore
) -> None:
    sign_in(client, "vera")
    head = seed(store, wp("WP1"), wp("WP2"))

    wait_folded(client, head)

    assert state(client)["position"] == head == 2


# -- what is refused before anything is recorded -----------------------------------------------

COMMANDS: dict[str, Json] = {
    "register": {"workpiece": "WP1", "x": 5_000.0, "y": 3_000.0},
    "dispatch": {"workpiece": "WP1"},
    "fail": {"crane": "crane-1"},
    "recover": {"crane": "crane-1", "to": "idle"},
}


@sqlite_only
@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize("reason", [None, "", "   "], ids=["missing", "empty", "blank"])
def test_a_command_without_a_reason_is_refused_naming_the_field(
    client: TestClient, olga: dict[str, str], store: EventStore, command: str, reason: str | None
) -> None:
    body = {**COMMANDS[command], "based_on": 0}
    if reason is not None:
        body["reason"] = reason

    answer = post(client, olga, command, body)

    assert answer.status_code == 422, answer.text
    assert any(error["loc"][-1] == "reason" for error in answer.json()["detail"])
    assert store.head() == 0


@sqlite_only
@pytest.mark.parametrize("command", COMMANDS)
def test_a_viewer_may_not_send_commands(
    client: TestClient, store: EventStore, command: str
) -> None:
    headers = sign_in(client, "vera")

    answer = post(client, headers, command, {**COMMANDS[command], "reason": "r", "based_on": 0})

    assert answer.status_code == 403
    assert "operator" in answer.json()["detail"]
    assert store.head() == 0


@sqlite_only
@pytest.mark.parametrize("command", COMMANDS)
def test_a_cookie_request_without_the_csrf_token_is_refused(
    client: TestClient, olga: dict[str, str], store: EventStore, command: str
) -> None:
    answer = post(client, {}, command, {**COMMANDS[command], "reason": "r", "based_on": 0})

    assert answer.status_code == 403
    assert CSRF_HEADER in answer.json()["detail"]
    assert store.head() == 0


@sqlite_only
@pytest.mark.parametrize(
    ("command", "body", "field"),
    [
        ("register", {"workpiece": "WP1", "x": 90_000.0, "y": 3_000.0}, "x"),
        ("register", {"workpiece": "WP1", "x": 5_000.0, "y": -1.0}, "y"),
        ("recover", {"crane": "crane-1", "to": "idle", "x": 5_000.0}, "y"),
        ("recover", {"crane": "crane-1", "to": "holding"}, "workpiece"),
    ],
)
def test_an_invalid_command_is_refused_naming_the_field(
    client: TestClient, olga: dict[str, str], command: str, body: Json, field: str
) -> None:
    answer = post(client, olga, command, {"reason": "r", "based_on": 0, **body})

    assert answer.status_code == 422, answer.text
    assert any(error["loc"][-1] == field for error in answer.json()["detail"]), answer.text


@sqlite_only
@pytest.mark.parametrize(
    ("body", "status", "why"),
    [
        ({"crane": "crane-9"}, 404, "no crane 'crane-9'"),  # the site has no such crane
        ({"crane": "crane-1", "based_on": 7}, 409, "position 7 is beyond the log's head"),
    ],
    ids=["unknown-crane", "based-on-the-future"],
)
def test_a_command_on_what_does_not_exist_is_404_or_stale(
    client: TestClient, olga: dict[str, str], body: Json, status: int, why: str
) -> None:
    answer = post(client, olga, "fail", {"reason": "r", "based_on": 0, **body})

    assert answer.status_code == status, answer.text
    assert why in answer.json()["detail"]
    if status == 409:
        assert answer.json()["conflict"] == "stale"


@pytest.mark.parametrize(
    ("command", "body", "why"),
    [
        ("recover", {"crane": "crane-2", "to": "idle"}, "not in Error"),
        ("register", {"workpiece": "WP14", "x": 1.0, "y": 1.0}, "already registered"),
        ("dispatch", {"workpiece": "WP99"}, "not registered"),
        ("fail", {"crane": "crane-1"}, "already in Error"),
        ("recover", {"crane": "crane-1", "to": "holding", "workpiece": "WP77"}, "not registered"),
    ],
)
def test_a_command_the_fsm_refuses_gets_409_with_the_reason(
    client: TestClient, olga: dict[str, str], store: EventStore, command: str, body: Json, why: str
) -> None:
    head = crane_1_failed(store)

    answer = post(client, olga, command, {**body, "reason": "r", "based_on": head})

    assert answer.status_code == 409, answer.text
    conflict = answer.json()
    assert conflict["conflict"] == "refused"
    assert why in conflict["detail"]
    assert conflict["position"] == head
    assert store.head() == head


# -- a command decided on a state that has changed ---------------------------------------------


def test_a_command_based_on_a_state_that_changed_gets_409_with_what_changed(
    client: TestClient, olga: dict[str, str], store: EventStore
) -> None:
    seen = crane_1_failed(store)
    # While olga decides, crane-2 takes WP14 away.
    seed(store, grasp(20, 20_000.0, crane="crane-2"))
    body = {"crane": "crane-1", "to": "holding", "workpiece": "WP14", "reason": "r"}

    answer = post(client, olga, "recover", {**body, "based_on": seen})

    assert answer.status_code == 409, answer.text
    conflict = answer.json()
    assert conflict["conflict"] == "stale"
    assert conflict["position"] == seen + 1
    (change,) = conflict["changes"]
    assert change["position"] == seen + 1
    assert change["fact"]["crane"] == "crane-2"
    assert [(e["type"], e["crane"], e["workpiece"]) for e in change["derived"]] == [
        ("Grasp", "crane-2", "WP14")
    ]
    assert store.head() == seen + 1


def test_facts_about_other_cranes_and_workpieces_do_not_make_a_command_stale(
    client: TestClient, olga: dict[str, str], store: EventStore
) -> None:
    seen = crane_1_failed(store)
    seed(store, grasp(20, 40_000.0, crane="crane-2"), wp("WP16", seconds=21))
    body = {"crane": "crane-1", "to": "holding", "workpiece": "WP14", "reason": "r"}

    answer = post(client, olga, "recover", {**body, "based_on": seen})

    assert answer.status_code == 201, answer.text
    assert answer.json()["position"] == seen + 3


def test_a_late_fact_about_the_crane_makes_the_recovery_stale(
    client: TestClient, olga: dict[str, str], store: EventStore
) -> None:
    seen = crane_1_failed(store)
    # Perception reports, late, a release crane-1 made before the operator looked.
    seed(
        store,
        ActivityObserved(
            time=at(15), crane="crane-1", activity="release", x=30_000.0, y=8_000.0, z=7_000.0
        ),
    )

    answer = post(
        client, olga, "recover", {"crane": "crane-1", "to": "idle", "reason": "r", "based_on": seen}
    )

    assert answer.status_code == 409
    assert [e["type"] for e in answer.json()["changes"][0]["derived"]] == ["Fail"]


# -- two operators at once ---------------------------------------------------------------------


class MeetingClock(ShopClock):
    """The server clock, read by a command after it has checked the state and before it
    appends: the first ``parties`` reads wait for each other, so every command has checked the
    same state before any of them appends (the race this test is about, made certain)."""

    def __init__(self, parties: int) -> None:
        super().__init__(NOW)
        self._barrier = threading.Barrier(parties)
        self._reads = 0
        self._reads_lock = threading.Lock()

    def __call__(self) -> datetime:
        with self._reads_lock:
            self._reads += 1
            meet = self._reads <= self._barrier.parties
        if meet:
            self._barrier.wait(timeout=DEADLINE_S)
        return super().__call__()


def test_two_operators_recovering_one_crane_at_once_one_succeeds_one_gets_409(
    database_url: str, store: EventStore, users: UserRegistry
) -> None:
    head = crane_1_failed(store)
    clock = MeetingClock(2)
    # Two app instances, each with its own store connections and projection: two API
    # processes on one database. Only the database can make one of them win.
    with open_store(database_url) as other_store:
        first = create_app(store, SITE, users=users, clock=clock)
        second = create_app(other_store, SITE, users=users, clock=clock)
        with TestClient(first) as olgas, TestClient(second) as omars:
            bodies = [
                (olgas, sign_in(olgas, "olga"), {"to": "holding", "workpiece": "WP14"}),
                (omars, sign_in(omars, "omar"), {"to": "idle"}),
            ]

            def recover(index: int) -> Any:
                browser, headers, body = bodies[index]
                full = {"crane": "crane-1", "reason": "mine", "based_on": head, **body}
                return post(browser, headers, "recover", full)

            with ThreadPoolExecutor(max_workers=2) as pool:
                answers = list(pool.map(recover, range(2)))

    codes = sorted(answer.status_code for answer in answers)
    assert codes == [201, 409], [answer.text for answer in answers]
    winner = next(a for a in answers if a.status_code == 201).json()
    loser = next(a for a in answers if a.status_code == 409).json()
    assert loser["conflict"] == "stale"
    assert [c["position"] for c in loser["changes"]] == [winner["position"]] == [head + 1]
    assert store.head() == head + 1


# -- suggestions --------------------------------------------------------------------------------


def test_a_crane_in_error_gets_ranked_suggestions_and_the_first_one_can_be_sent_as_is(
    client: TestClient, olga: dict[str, str], store: EventStore
) -> None:
    head = crane_1_failed(store)
    wait_folded(client, head)

    answer = client.get("/api/cranes/crane-1/suggestions")

    assert answer.status_code == 200, answer.text
    found = answer.json()
    assert (found["state"], found["position"]) == ("Error", head)
    assert "no workpiece within 800 mm" in found["error"]
    first = found["suggestions"][0]
    assert first["rank"] == 1
    assert first["recover"] | {"reason": "-"} == {
        "crane": "crane-1", "to": "holding", "workpiece": "WP14", "reason": "-", "based_on": head,
    }  # fmt: skip
    assert first["distance_mm"] == pytest.approx(1_200.0)
    assert first["evidence"]
    assert sum(s["score"] for s in found["suggestions"]) == pytest.approx(1.0)

    accepted = post(client, olga, "recover", first["recover"])

    assert accepted.status_code == 201, accepted.text
    assert accepted.json()["fact"]["reason"].startswith("accepted suggestion 1: ")
    wait_folded(client, accepted.json()["position"])
    assert client.get("/api/cranes/crane-1/suggestions").json()["suggestions"] == []


@sqlite_only
def test_suggestions_for_a_crane_the_site_does_not_have_are_404(
    client: TestClient, olga: dict[str, str]
) -> None:
    assert client.get("/api/cranes/crane-9/suggestions").status_code == 404


@sqlite_only
def test_an_idle_recover_suggestion_can_be_sent_as_is(
    client: TestClient, olga: dict[str, str], store: EventStore
) -> None:
    head = seed(store, wp("WP14"), grasp(10, 30_000.0))
    wait_folded(client, head)

    (first, *_) = client.get("/api/cranes/crane-1/suggestions").json()["suggestions"]

    assert first["recover"]["to"] == "idle"
    assert post(client, olga, "recover", first["recover"]).status_code == 201
