"""The ingest API (backend/api/ingest.py) over a real store, on SQLite and on PostgreSQL.

A perception worker posts batches of recorded facts and crane positions with its bearer token.
What it may rely on: a batch is appended whole or not at all, a resend appends nothing, an
event id reused for other content is refused by name, a bad item is named by index and field,
and a token that is missing, unknown, revoked or without the ``ingest`` scope gets nowhere.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from backend.api.app import create_app
from backend.api.ingest import MAX_BATCH_ITEMS, ingest_router
from backend.domain.events import ActivityObserved, CranePosition, WorkpieceRegistered
from backend.domain.timestamps import format_time
from backend.sites import default_site
from backend.store import EventStore
from backend.store.tokens import TokenRegistry, open_token_registry
from backend.store.users import UserRegistry, open_user_registry
from tests.support.accounts import FAST_ARGON2, PASSWORD, sign_in
from tests.support.databases import sqlite_only

T0 = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)
Json = dict[str, Any]


def at(seconds: float) -> str:
    return format_time(T0 + timedelta(seconds=seconds))


def observed(seconds: float, **changes: Any) -> Json:
    fact = {
        "type": "ActivityObserved",
        "time": at(seconds),
        "crane": "crane-1",
        "activity": "grasp",
        "x": 20_000.0,
        "y": 8_000.0,
        "z": 0.0,
        "confidence": 0.93,
    }
    return {**fact, **changes}


def registered(workpiece: str, seconds: float = 0.0) -> Json:
    return {
        "type": "WorkpieceRegistered",
        "time": at(seconds),
        "workpiece": workpiece,
        "x": 20_000.0,
        "y": 8_000.0,
    }


def position(seconds: float, crane: str = "crane-1", x: float = 20_000.0) -> Json:
    return {"crane": crane, "time": at(seconds), "x": x, "y": 8_000.0, "z": 7_000.0}


@pytest.fixture
def tokens(database_url: str) -> Iterator[TokenRegistry]:
    with open_token_registry(database_url) as registry:
        yield registry


@pytest.fixture
def users(database_url: str) -> Iterator[UserRegistry]:
    """The people of the plant: one supervisor, who watches the live state."""
    with open_user_registry(database_url, hasher=FAST_ARGON2) as registry:
        registry.add("supervisor", "viewer", PASSWORD)
        yield registry


@pytest.fixture
def client(store: EventStore, tokens: TokenRegistry, users: UserRegistry) -> Iterator[TestClient]:
    with TestClient(create_app(store, default_site(), tokens=tokens, users=users)) as client:
        yield client


@pytest.fixture
def worker(tokens: TokenRegistry) -> dict[str, str]:
    """The headers of a perception worker holding an ``ingest`` token."""
    secret = tokens.create("site-1-perception", ["ingest"]).secret
    return {"Authorization": f"Bearer {secret}"}


def post_facts(client: TestClient, headers: dict[str, str], facts: list[Any]) -> Any:
    return client.post("/api/ingest/facts", json={"facts": facts}, headers=headers)


# -- appending facts --------------------------------------------------------------------------


def test_a_batch_of_facts_is_appended_in_order(
    client: TestClient, worker: dict[str, str], store: EventStore
) -> None:
    batch = [registered("WP1"), observed(10), observed(20, activity="release")]

    answer = post_facts(client, worker, batch)

    assert answer.status_code == 200
    assert answer.json() == {"appended": 3, "duplicates": 0, "head": 3}
    logged = [fact.to_json() for fact in store.read()]
    assert [{k: v for k, v in fact.items() if k != "recorded"} for fact in logged] == batch


def test_resending_a_batch_appends_nothing_and_says_so(
    client: TestClient, worker: dict[str, str], store: EventStore
) -> None:
    batch = [registered("WP1"), observed(10, id="c1-grasp-0600")]
    post_facts(client, worker, batch)

    answer = post_facts(client, worker, batch)

    assert answer.status_code == 200
    assert answer.json() == {"appended": 0, "duplicates": 2, "head": 2}
    assert store.head() == 2


def test_a_batch_overlapping_what_is_logged_appends_only_the_new_facts(
    client: TestClient, worker: dict[str, str], store: EventStore
) -> None:
    post_facts(client, worker, [observed(10), observed(20)])

    answer = post_facts(client, worker, [observed(20), observed(30), observed(30)])

    assert answer.json() == {"appended": 1, "duplicates": 2, "head": 3}


@sqlite_only
def test_an_empty_batch_is_accepted_and_changes_nothing(
    client: TestClient, worker: dict[str, str]
) -> None:
    answer = post_facts(client, worker, [])

    assert answer.status_code == 200
    assert answer.json() == {"appended": 0, "duplicates": 0, "head": 0}


def test_an_event_id_reused_for_other_content_is_409_naming_it_and_nothing_is_appended(
    client: TestClient, worker: dict[str, str], store: EventStore
) -> None:
    post_facts(client, worker, [observed(10, id="c1-grasp-0600")])

    answer = post_facts(
        client,
        worker,
        [registered("WP7"), observed(10, id="c1-grasp-0600", x=21_000.0), observed(40)],
    )

    assert answer.status_code == 409
    assert answer.json()["event_id"] == "c1-grasp-0600"
    assert "c1-grasp-0600" in answer.json()["detail"]
    assert "nothing from this batch was appended" in answer.json()["detail"]
    assert store.head() == 1


def test_an_id_used_twice_within_one_batch_for_different_facts_is_409_too(
    client: TestClient, worker: dict[str, str], store: EventStore
) -> None:
    answer = post_facts(
        client, worker, [observed(10, id="dup"), registered("WP1"), observed(11, id="dup")]
    )

    assert answer.status_code == 409
    assert answer.json()["event_id"] == "dup"
    assert store.head() == 0


@sqlite_only
def test_ingested_facts_reach_the_live_state(client: TestClient, worker: dict[str, str]) -> None:
    post_facts(client, worker, [registered("WP1")])
    sign_in(client, "supervisor")  # the state is for people; the worker only writes

    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        state = client.get("/api/state").json()
        if "WP1" in state["workpieces"]:
            break
        time.sleep(0.01)
    assert state["workpieces"]["WP1"]["state"] == "Placed"


# -- refusing bad batches ---------------------------------------------------------------------


@sqlite_only
@pytest.mark.parametrize(
    ("facts", "loc", "message"),
    [
        ([observed(0), observed(1, x="far")], ["body", "facts", 1, "x"], "valid number"),
        (
            [observed(0), {k: v for k, v in observed(1).items() if k != "crane"}],
            ["body", "facts", 1, "crane"],
            "Field required",
        ),
        ([observed(0, activity="wave")], ["body", "facts", 0, "activity"], "'grasp'"),
        ([observed(0, time="06:00")], ["body", "facts", 0, "time"], ""),
        ([observed(0, colour="red")], ["body", "facts", 0, "colour"], "Extra inputs"),
        ([{"type": "Grasp", "time": at(0)}], ["body", "facts", 0, "type"], "derived event"),
        ([{"type": "Teleported"}], ["body", "facts", 0, "type"], "unknown event type"),
        ([registered("WP1"), "WP2"], ["body", "facts", 1], "JSON object"),
        (
            [{"type": "CraneRecovered", "time": at(0), "crane": "crane-1", "to": "holding"}],
            ["body", "facts", 0],
            "must name the workpiece",
        ),
    ],
)
def test_a_bad_item_is_named_by_its_index_and_field_and_nothing_is_appended(
    client: TestClient,
    worker: dict[str, str],
    store: EventStore,
    facts: list[Any],
    loc: list[Any],
    message: str,
) -> None:
    answer = post_facts(client, worker, facts)

    assert answer.status_code == 422
    errors = answer.json()["detail"]
    assert [error["loc"] for error in errors] == [loc]
    assert message in errors[0]["msg"]
    assert store.head() == 0


@sqlite_only
def test_every_bad_item_of_a_batch_is_reported_at_once(
    client: TestClient, worker: dict[str, str]
) -> None:
    answer = post_facts(client, worker, [observed(0, x="a"), observed(1), observed(2, y=None)])

    assert [e["loc"] for e in answer.json()["detail"]] == [
        ["body", "facts", 0, "x"],
        ["body", "facts", 2, "y"],
    ]


@sqlite_only
@pytest.mark.parametrize(
    ("body", "loc"),
    [
        (b'{"facts": [', ["body"]),
        (b"[]", ["body"]),
        (b'{"fact": []}', ["body", "facts"]),
        (b'{"facts": {}}', ["body", "facts"]),
    ],
)
def test_a_body_that_is_not_a_batch_is_named_as_such(
    client: TestClient, worker: dict[str, str], body: bytes, loc: list[str]
) -> None:
    answer = client.post(
        "/api/ingest/facts", content=body, headers={**worker, "Content-Type": "application/json"}
    )

    assert answer.status_code == 422
    assert answer.json()["detail"][0]["loc"] == loc


@sqlite_only
def test_a_batch_over_the_limit_is_413_with_what_to_do(
    client: TestClient, worker: dict[str, str], store: EventStore
) -> None:
    answer = post_facts(client, worker, [observed(s) for s in range(MAX_BATCH_ITEMS + 1)])

    assert answer.status_code == 413
    assert f"at most {MAX_BATCH_ITEMS}" in answer.json()["detail"]
    assert "split" in answer.json()["detail"]
    assert store.head() == 0


@sqlite_only
def test_a_body_over_the_byte_limit_is_413_before_it_is_parsed(
    store: EventStore, tokens: TokenRegistry, worker: dict[str, str]
) -> None:
    app = FastAPI()
    app.include_router(ingest_router(store, tokens, max_body_bytes=1_000))

    with TestClient(app) as small:
        answer = post_facts(small, worker, [observed(s) for s in range(20)])

    assert answer.status_code == 413
    assert "1000 bytes" in answer.json()["detail"]


# -- tokens -----------------------------------------------------------------------------------


@sqlite_only
def test_no_token_is_401_with_a_bearer_challenge(client: TestClient, store: EventStore) -> None:
    answer = post_facts(client, {}, [observed(0)])

    assert answer.status_code == 401
    assert answer.headers["WWW-Authenticate"].startswith("Bearer")
    assert "Authorization: Bearer" in answer.json()["detail"]
    assert store.head() == 0


@sqlite_only
@pytest.mark.parametrize(
    "authorization",
    ["Bearer ftk_not-a-token-anybody-issued", "Bearer nonsense", "Basic dXNlcjpwYXNz", "Bearer"],
)
def test_an_unknown_or_malformed_token_is_401(
    client: TestClient, worker: dict[str, str], store: EventStore, authorization: str
) -> None:
    answer = post_facts(client, {"Authorization": authorization}, [observed(0)])

    assert answer.status_code == 401
    assert store.head() == 0


def test_a_revoked_token_is_401_from_the_next_request_on(
    client: TestClient, worker: dict[str, str], tokens: TokenRegistry, store: EventStore
) -> None:
    assert post_facts(client, worker, [observed(0)]).status_code == 200

    tokens.revoke("site-1-perception")
    answer = post_facts(client, worker, [observed(1)])

    assert answer.status_code == 401
    assert "revoked" in answer.json()["detail"]
    assert 'error="invalid_token"' in answer.headers["WWW-Authenticate"]
    assert store.head() == 1


def test_a_token_without_the_ingest_scope_is_403(
    client: TestClient, tokens: TokenRegistry, store: EventStore
) -> None:
    secret = tokens.create("monthly-report", ["export"]).secret

    for endpoint, body in [
        ("/api/ingest/facts", {"facts": [observed(0)]}),
        ("/api/ingest/telemetry", {"positions": [position(0)]}),
    ]:
        answer = client.post(endpoint, json=body, headers={"Authorization": f"Bearer {secret}"})
        assert answer.status_code == 403
        assert "'ingest'" in answer.json()["detail"]
    assert store.head() == 0
    assert store.read_positions("crane-1") == []


@sqlite_only
def test_an_app_without_a_token_registry_lets_no_one_ingest(store: EventStore) -> None:
    with TestClient(create_app(store, default_site())) as client:
        answer = post_facts(client, {"Authorization": "Bearer ftk_anything"}, [observed(0)])

    assert answer.status_code == 401


@sqlite_only
def test_token_secrets_are_never_logged(
    client: TestClient, worker: dict[str, str], caplog: pytest.LogCaptureFixture
) -> None:
    secret = worker["Authorization"].removeprefix("Bearer ")
    with caplog.at_level(logging.DEBUG):
        post_facts(client, worker, [observed(0)])
        post_facts(client, worker, [observed(0, x="bad")])
        post_facts(client, {"Authorization": f"Bearer {secret}x"}, [observed(1)])

    assert "site-1-perception" in caplog.text  # what was logged names the token, not its secret
    assert secret not in caplog.text


# -- telemetry --------------------------------------------------------------------------------


def test_telemetry_is_stored_and_a_resend_stores_nothing_twice(
    client: TestClient, worker: dict[str, str], store: EventStore
) -> None:
    batch = [position(s, x=1_000.0 * s) for s in range(4)] + [position(0, crane="crane-2")]

    first = client.post("/api/ingest/telemetry", json={"positions": batch}, headers=worker)
    again = client.post("/api/ingest/telemetry", json={"positions": batch}, headers=worker)
    more = client.post(
        "/api/ingest/telemetry", json={"positions": [*batch[2:4], position(4)]}, headers=worker
    )

    assert first.json() == {"appended": 5, "duplicates": 0}
    assert again.json() == {"appended": 0, "duplicates": 5}
    assert more.json() == {"appended": 1, "duplicates": 2}
    assert [p.x for p in store.read_positions("crane-1")] == [
        0.0,
        1_000.0,
        2_000.0,
        3_000.0,
        20_000.0,
    ]
    assert len(store.read_positions("crane-2")) == 1
    assert store.head() == 0  # telemetry is not the log


@sqlite_only
def test_telemetry_items_are_crane_positions_named_by_index_and_field(
    client: TestClient, worker: dict[str, str], store: EventStore
) -> None:
    bad = [position(0), {**position(1), "z": None}, observed(2)]

    answer = client.post("/api/ingest/telemetry", json={"positions": bad}, headers=worker)

    assert answer.status_code == 422
    locs = [error["loc"] for error in answer.json()["detail"]]
    assert ["body", "positions", 1, "z"] in locs
    assert ["body", "positions", 2, "type"] in locs
    assert store.read_positions("crane-1") == []


@sqlite_only
def test_a_telemetry_batch_over_the_limit_is_413(
    client: TestClient, worker: dict[str, str]
) -> None:
    batch = [position(s / 1000) for s in range(MAX_BATCH_ITEMS + 1)]

    answer = client.post("/api/ingest/telemetry", json={"positions": batch}, headers=worker)

    assert answer.status_code == 413


def test_the_models_workers_send_are_what_the_api_takes(
    client: TestClient, worker: dict[str, str], store: EventStore
) -> None:
    fact = ActivityObserved(time=T0, crane="crane-1", activity="none", x=1.0, y=2.0, z=3.0)
    registration = WorkpieceRegistered(time=T0, workpiece="WP1", x=1.0, y=2.0)
    crane = CranePosition(time=T0, crane="crane-1", x=1.0, y=2.0, z=3.0, cameras=("c1", "c3"))

    facts = post_facts(client, worker, [fact.to_json(), registration.to_json()])
    telemetry = client.post(
        "/api/ingest/telemetry", json={"positions": [crane.to_json()]}, headers=worker
    )

    assert facts.json()["appended"] == 2
    assert telemetry.json()["appended"] == 1
    assert store.read_positions("crane-1") == [crane]
    assert [f.event_id for f in store.read()] == [fact.event_id, registration.event_id]
