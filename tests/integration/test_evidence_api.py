"""Evidence over a real store (SQLite and PostgreSQL): a worker posts the keyframes of the
primitives it recognised, an operator reads them by event. Written once: a resend stores
nothing, other bytes under a taken key are refused with nothing of their batch stored."""

from __future__ import annotations

import base64
from collections.abc import Iterator
from typing import Any

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.api.app import create_app
from backend.sites import default_site
from backend.store import EventStore
from backend.store.tokens import open_token_registry
from backend.store.users import open_user_registry
from tests.support.accounts import FAST_ARGON2, PASSWORD, sign_in

EVENT = "0b7c5d0e-93a4-5c1b-9d43-8f2b6a1e4c11"
SHOWN_AT = "2024-10-01T06:03:00Z"


def jpeg(grey: int) -> bytes:
    ok, data = cv2.imencode(".jpg", np.full((24, 32, 3), grey, np.uint8))
    assert ok
    return bytes(data.tobytes())


def item(camera: str = "c1", kind: str = "crop", grey: int = 80, **changes: Any) -> dict[str, Any]:
    body = {
        "event_id": EVENT,
        "camera": camera,
        "kind": kind,
        "time": SHOWN_AT,
        "jpeg": base64.b64encode(jpeg(grey)).decode(),
    }
    return {**body, **changes}


@pytest.fixture
def client(store: EventStore, database_url: str) -> Iterator[tuple[TestClient, dict[str, str]]]:
    with (
        open_user_registry(database_url, hasher=FAST_ARGON2) as users,
        open_token_registry(database_url) as tokens,
    ):
        users.add("otto", "operator", PASSWORD)
        worker = {"Authorization": f"Bearer {tokens.create('site', ['ingest']).secret}"}
        with TestClient(create_app(store, default_site(), users=users, tokens=tokens)) as http:
            yield http, worker


def post(http: TestClient, worker: dict[str, str], items: list[dict[str, Any]]) -> Any:
    return http.post("/api/ingest/evidence", json={"evidence": items}, headers=worker)


def test_an_operator_reads_each_keyframe_of_an_event_as_it_was_sent(
    client: tuple[TestClient, dict[str, str]],
) -> None:
    http, worker = client
    sent = [item("c1", "crop", 80), item("c1", "frame", 90), item("c3", "crop", 100)]
    answer = post(http, worker, sent)
    assert answer.status_code == 200, answer.text
    assert answer.json() == {"stored": 3, "duplicates": 0}
    sign_in(http, "otto")

    listed = http.get(f"/api/events/{EVENT}/evidence").json()

    assert [(k["camera"], k["kind"]) for k in listed["keyframes"]] == [
        ("c1", "crop"),
        ("c1", "frame"),
        ("c3", "crop"),
    ]
    assert listed["keyframes"][0]["time"] == "2024-10-01T06:03:00Z"
    for keyframe, grey in zip(listed["keyframes"], (80, 90, 100), strict=True):
        image = http.get(keyframe["url"])
        assert image.status_code == 200
        assert image.headers["content-type"] == "image/jpeg"
        assert image.content == jpeg(grey)
        assert keyframe["size"] == len(image.content)


def test_a_resend_stores_nothing_twice(client: tuple[TestClient, dict[str, str]]) -> None:
    http, worker = client
    post(http, worker, [item("c1", "crop"), item("c2", "frame")])

    again = post(http, worker, [item("c1", "crop"), item("c2", "frame")])

    assert again.json() == {"stored": 0, "duplicates": 2}


def test_other_bytes_under_a_taken_key_are_refused_and_nothing_of_the_batch_is_stored(
    client: tuple[TestClient, dict[str, str]],
) -> None:
    http, worker = client
    post(http, worker, [item("c1", "crop", grey=80)])

    answer = post(http, worker, [item("c2", "crop"), item("c1", "crop", grey=200)])

    assert answer.status_code == 409
    body = answer.json()
    assert (body["event_id"], body["camera"], body["kind"]) == (EVENT, "c1", "crop")
    assert "nothing from this batch was stored" in body["detail"]
    sign_in(http, "otto")
    listed = http.get(f"/api/events/{EVENT}/evidence").json()["keyframes"]
    assert [(k["camera"], k["kind"]) for k in listed] == [("c1", "crop")]
    assert http.get(listed[0]["url"]).content == jpeg(80)


@pytest.mark.parametrize(
    ("changes", "field", "problem"),
    [
        ({"camera": "c9"}, "camera", "no camera 'c9'"),
        ({"kind": "thumb"}, "kind", "'crop' or 'frame'"),
        ({"jpeg": "not base64!"}, "jpeg", "not base64"),
        ({"jpeg": base64.b64encode(b"GIF89a....").decode()}, "jpeg", "not a JPEG"),
        ({"time": "2024-10-01T06:03:00"}, "time", "offset"),
    ],
)
def test_a_bad_item_is_named_by_index_and_field(
    client: tuple[TestClient, dict[str, str]], changes: dict[str, Any], field: str, problem: str
) -> None:
    http, worker = client

    answer = post(http, worker, [item("c1"), {**item("c2"), **changes}])

    assert answer.status_code == 422, answer.text
    (error,) = answer.json()["detail"]
    assert error["loc"] == ["body", "evidence", 1, field]
    assert problem in error["msg"]
    sign_in(http, "otto")
    assert http.get(f"/api/events/{EVENT}/evidence").json()["keyframes"] == []


def test_a_keyframe_never_sent_is_404(client: tuple[TestClient, dict[str, str]]) -> None:
    http, _ = client
    sign_in(http, "otto")

    answer = http.get(f"/api/events/{EVENT}/evidence/c1/frame")

    assert answer.status_code == 404
    assert "has no frame from camera 'c1'" in answer.json()["detail"]
