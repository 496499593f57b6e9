"""What the API takes, exactly as its description says: the cases Schemathesis found, as specs.

Pydantic's lax parsing read ``?at=0.5`` as an instant in 1970 and ``"z": false`` as 0 mm; a fact
at year 1 was stored and every later command answered 500; a 405 named only some of the path's
methods. Each is now refused or answered as described (``backend.api.query_types``,
``backend.domain.timestamps``, ``backend.api.contract``).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import get_args

import pytest
from fastapi.testclient import TestClient

from backend.api.app import create_app
from backend.api.query_types import EventType
from backend.domain.events import DERIVED_TYPES, FACT_TYPES
from backend.sites import default_site
from backend.store import open_store
from backend.store.migrate import upgrade
from backend.store.tokens import open_token_registry
from backend.store.users import open_user_registry
from tests.support.accounts import FAST_ARGON2, PASSWORD, sign_in


@pytest.fixture
def api(tmp_path: Path) -> Iterator[tuple[TestClient, dict[str, str], dict[str, str]]]:
    """A client signed in as an operator (its CSRF header), and a worker's token header."""
    url = f"sqlite:///{tmp_path / 'events.db'}"
    upgrade(url)
    with (
        open_store(url) as store,
        open_token_registry(url) as tokens,
        open_user_registry(url, hasher=FAST_ARGON2) as users,
    ):
        users.add("olga", "operator", PASSWORD)
        worker = {"Authorization": f"Bearer {tokens.create('w', ['ingest']).secret}"}
        client = TestClient(create_app(store, default_site(), tokens=tokens, users=users))
        yield client, sign_in(client, "olga"), worker


def test_an_instant_given_as_a_number_is_refused_and_named(
    api: tuple[TestClient, dict[str, str], dict[str, str]],
) -> None:
    client, _, _ = api
    for url in ("/api/state?at=0.5", "/api/events?since=1700000000"):
        answer = client.get(url)
        assert answer.status_code == 422, answer.text
        assert "is a number: give an ISO 8601 instant" in answer.text
    assert client.get("/api/state?at=2024-10-01T06:00:00Z").status_code == 200


def test_a_boolean_is_no_coordinate_and_no_log_position(
    api: tuple[TestClient, dict[str, str], dict[str, str]],
) -> None:
    client, csrf, _ = api
    command = {"based_on": 0, "reason": "arrived", "workpiece": "wp-1", "x": 1000.0, "y": 500.0}
    for field, value in (("z", False), ("based_on", True), ("x", "1000")):
        answer = client.post("/api/commands/register", headers=csrf, json={**command, field: value})
        assert answer.status_code == 422, answer.text
        assert answer.json()["detail"][0]["loc"][-1] == field
    registered = client.post("/api/commands/register", headers=csrf, json={**command, "z": 0})
    assert registered.status_code == 201, registered.text


def test_a_fact_outside_the_floors_times_is_refused_and_the_log_stays_usable(
    api: tuple[TestClient, dict[str, str], dict[str, str]],
) -> None:
    client, csrf, worker = api
    fact = {"type": "WorkpieceRegistered", "workpiece": "wp-1", "x": 1000.0, "y": 500.0}
    for time in ("0001-01-01T00:00:00Z", "9999-12-31T23:59:59.999Z"):
        answer = client.post(
            "/api/ingest/facts", headers=worker, json={"facts": [{**fact, "time": time}]}
        )
        assert answer.status_code == 422, answer.text
        assert "outside the times forgetrace takes" in answer.text
    telemetry = {"crane": "crane-1", "time": "2024-10-01T06:00:00Z", "x": 1.0, "y": 2.0, "z": True}
    refused = client.post("/api/ingest/telemetry", headers=worker, json={"positions": [telemetry]})
    assert refused.status_code == 422, refused.text
    assert refused.json()["detail"][0]["loc"] == ["body", "positions", 0, "z"]
    command = {"based_on": 0, "reason": "arrived", "workpiece": "wp-2", "x": 1000.0, "y": 500.0}
    assert client.post("/api/commands/register", headers=csrf, json=command).status_code == 201
    assert client.get("/api/events?workpiece=wp-2").status_code == 200


def test_a_command_on_an_unknown_crane_is_404_and_one_based_on_the_future_is_stale(
    api: tuple[TestClient, dict[str, str], dict[str, str]],
) -> None:
    client, csrf, _ = api
    fail = {"based_on": 0, "reason": "stuck", "crane": "crane-9"}
    unknown = client.post("/api/commands/fail", headers=csrf, json=fail)
    assert unknown.status_code == 404, unknown.text
    ahead = client.post(
        "/api/commands/fail", headers=csrf, json={**fail, "crane": "crane-1", "based_on": 50}
    )
    assert ahead.status_code == 409, ahead.text
    assert ahead.json()["conflict"] == "stale"
    assert ahead.json()["position"] == 0


def test_a_405_names_every_method_of_the_path(
    api: tuple[TestClient, dict[str, str], dict[str, str]],
) -> None:
    client, _, _ = api
    answer = client.put("/api/session")
    assert answer.status_code == 405
    assert answer.headers["allow"] == "DELETE, GET, POST"


def test_every_secured_operation_documents_401_and_403_and_every_body_400(
    api: tuple[TestClient, dict[str, str], dict[str, str]],
) -> None:
    client, _, _ = api
    schema = client.get("/openapi.json").json()
    for path, operations in schema["paths"].items():
        for method, operation in operations.items():
            answers = operation["responses"]
            if operation.get("security"):
                assert {"401", "403"} <= set(answers), f"{method.upper()} {path}"
            if "requestBody" in operation:
                assert "400" in answers, f"{method.upper()} {path}"


def test_the_event_type_filter_lists_every_fact_and_derived_type() -> None:
    assert set(get_args(EventType)) == {*FACT_TYPES, *DERIVED_TYPES}


def test_a_log_position_beyond_64_bits_is_refused_not_a_server_error(
    api: tuple[TestClient, dict[str, str], dict[str, str]],
) -> None:
    client, _, _ = api
    for url in (f"/api/events?after={2**63}", f"/api/live?after={2**63}"):
        answer = client.get(url)
        assert answer.status_code == 422, answer.text
        assert answer.json()["detail"][0]["loc"] == ["query", "after"]
