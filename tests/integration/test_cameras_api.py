"""The camera page's API: ingest reports each camera's health and latest annotated frame, anyone
signed in reads them, and a camera password never comes back out, whatever a worker sent."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.api.app import create_app
from backend.api.cameras import MAX_FRAME_BYTES
from backend.sites import default_site
from backend.store import EventStore
from backend.store.tokens import open_token_registry
from backend.store.users import open_user_registry
from tests.support.accounts import FAST_ARGON2, PASSWORD, sign_in
from tests.support.databases import sqlite_only

pytestmark = sqlite_only
FRAME_TIME = "2024-10-01T06:00:05Z"
CREDENTIAL = "hunter2-camera-secret"


def report(camera: str = "c1", **changes: Any) -> dict[str, Any]:
    body = {
        "camera": camera,
        "state": "live",
        "fps": 0.98,
        "frames_received": 120,
        "last_frame_time": FRAME_TIME,
        "reconnects": 1,
        "last_error": None,
    }
    return {**body, **changes}


def jpeg(width: int = 64, height: int = 48) -> bytes:
    ok, data = cv2.imencode(".jpg", np.full((height, width, 3), 90, np.uint8))
    assert ok
    return bytes(data.tobytes())


@pytest.fixture
def client(store: EventStore, database_url: str) -> Iterator[tuple[TestClient, dict[str, str]]]:
    with (
        open_user_registry(database_url, hasher=FAST_ARGON2) as users,
        open_token_registry(database_url) as tokens,
    ):
        users.add("vera", "viewer", PASSWORD)
        users.add("adam", "admin", PASSWORD)
        worker = {"Authorization": f"Bearer {tokens.create('site', ['ingest']).secret}"}
        with TestClient(create_app(store, default_site(), users=users, tokens=tokens)) as http:
            yield http, worker


def post_frame(
    http: TestClient, worker: dict[str, str], body: bytes, camera: str = "c1", **headers: str
) -> Any:
    return http.post(
        f"/api/ingest/cameras/{camera}/frame",
        params={"time": FRAME_TIME},
        content=body,
        headers={**worker, "Content-Type": "image/jpeg", **headers},
    )


def test_a_reported_camera_shows_its_health_and_the_others_are_unknown(
    client: tuple[TestClient, dict[str, str]],
) -> None:
    http, worker = client
    answer = http.post("/api/ingest/cameras", json={"cameras": [report()]}, headers=worker)
    assert answer.status_code == 200, answer.text
    assert answer.json() == {"accepted": 1}
    sign_in(http, "vera")

    cameras = http.get("/api/cameras").json()["cameras"]

    assert [(c["camera"], c["state"]) for c in cameras] == [
        ("c1", "live"),
        ("c2", "unknown"),
        ("c3", "unknown"),
    ]
    assert (cameras[0]["fps"], cameras[0]["frames_received"]) == (0.98, 120)
    assert cameras[0]["reported_at"] is not None
    assert cameras[0]["frame_time"] is None


def test_the_latest_frame_is_served_as_sent(client: tuple[TestClient, dict[str, str]]) -> None:
    http, worker = client
    sent = jpeg()
    assert post_frame(http, worker, sent).status_code == 204
    sign_in(http, "vera")

    answer = http.get("/api/cameras/c1/frame")

    assert answer.status_code == 200
    assert answer.headers["content-type"] == "image/jpeg"
    assert answer.headers["cache-control"] == "no-store"
    assert answer.content == sent
    listed = http.get("/api/cameras").json()["cameras"][0]
    assert listed["frame_time"] == "2024-10-01T06:00:05Z"


def test_a_camera_without_a_frame_or_unknown_to_the_site_is_404(
    client: tuple[TestClient, dict[str, str]],
) -> None:
    http, _ = client
    sign_in(http, "vera")

    assert "no frame yet" in http.get("/api/cameras/c2/frame").json()["detail"]
    assert "no camera 'c9'" in http.get("/api/cameras/c9/frame").json()["detail"]


@pytest.mark.parametrize(
    ("body", "headers", "status", "problem"),
    [
        (b"GIF89a not a jpeg", {}, 422, "not a JPEG"),
        (jpeg()[:-2], {}, 422, "not a JPEG"),
        (jpeg(), {"Content-Type": "image/png"}, 415, "image/jpeg, not 'image/png'"),
        (b"\xff\xd8\xff" + bytes(MAX_FRAME_BYTES) + b"\xff\xd9", {}, 413, "bytes"),
    ],
    ids=["not-a-jpeg", "truncated", "png", "too-large"],
)
def test_a_bad_frame_is_refused_and_the_last_good_one_stays(
    client: tuple[TestClient, dict[str, str]],
    body: bytes,
    headers: dict[str, str],
    status: int,
    problem: str,
) -> None:
    http, worker = client
    good = jpeg()
    post_frame(http, worker, good)

    answer = post_frame(http, worker, body, **headers)

    assert answer.status_code == status, answer.text
    assert problem in answer.json()["detail"]
    sign_in(http, "vera")
    assert http.get("/api/cameras/c1/frame").content == good


@pytest.mark.parametrize(
    ("cameras", "field"),
    [
        ([report(state="asleep")], "state"),
        ([report(fps=-1)], "fps"),
        ([report(fps="1")], "fps"),
        ([report(frames_received=True)], "frames_received"),
        ([report(last_frame_time="2024-10-01T06:00:05")], "last_frame_time"),
        ([report(colour="red")], "colour"),
    ],
)
def test_a_bad_report_names_its_field_and_keeps_nothing(
    client: tuple[TestClient, dict[str, str]], cameras: list[dict[str, Any]], field: str
) -> None:
    http, worker = client

    answer = http.post("/api/ingest/cameras", json={"cameras": cameras}, headers=worker)

    assert answer.status_code == 422, answer.text
    assert answer.json()["detail"][0]["loc"] == ["body", "cameras", 0, field]
    sign_in(http, "vera")
    assert http.get("/api/cameras").json()["cameras"][0]["state"] == "unknown"


def test_a_report_for_a_camera_the_site_lacks_is_refused_whole(
    client: tuple[TestClient, dict[str, str]],
) -> None:
    http, worker = client

    answer = http.post(
        "/api/ingest/cameras", json={"cameras": [report(), report("c9")]}, headers=worker
    )

    assert answer.status_code == 422
    assert "no camera 'c9'" in answer.json()["detail"]
    sign_in(http, "vera")
    assert http.get("/api/cameras").json()["cameras"][0]["state"] == "unknown"


def test_a_camera_password_in_a_workers_error_never_reaches_a_reader(
    client: tuple[TestClient, dict[str, str]],
) -> None:
    http, worker = client
    error = f"could not open rtsp://admin:{CREDENTIAL}@10.0.0.5/stream1: timed out"
    http.post(
        "/api/ingest/cameras",
        json={"cameras": [report(state="down", last_error=error)]},
        headers=worker,
    )

    for user in ("vera", "adam"):
        sign_in(http, user)
        answer = http.get("/api/cameras")
        assert CREDENTIAL not in answer.text
        assert "rtsp://*:*@10.0.0.5/stream1" in answer.json()["cameras"][0]["last_error"]


def test_metrics_give_each_cameras_frame_rate_and_whether_it_is_up(
    client: tuple[TestClient, dict[str, str]],
) -> None:
    http, worker = client
    http.post(
        "/api/ingest/cameras",
        json={"cameras": [report("c1"), report("c2", state="down", fps=0.0)]},
        headers=worker,
    )
    sign_in(http, "adam")

    text = http.get("/metrics").text

    assert 'forgetrace_camera_fps{camera="c1"} 0.98' in text
    assert 'forgetrace_camera_up{camera="c1"} 1.0' in text
    assert 'forgetrace_camera_up{camera="c2"} 0.0' in text
    assert 'forgetrace_camera_up{camera="c3"} 0.0' in text


@pytest.mark.parametrize("body", [b"\x80", b"{", b"[]"], ids=["not-utf-8", "cut-short", "a-list"])
def test_a_body_that_is_no_report_at_all_is_422_not_a_crash(
    client: tuple[TestClient, dict[str, str]], body: bytes
) -> None:
    http, worker = client

    answer = http.post(
        "/api/ingest/cameras",
        content=body,
        headers={**worker, "Content-Type": "application/json"},
    )

    assert answer.status_code == 422, answer.text
    assert answer.json()["detail"][0]["loc"][0] == "body"
