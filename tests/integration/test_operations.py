"""Operations: readiness, the Prometheus metrics and the structured request log, on SQLite.

Who may call ``/api/ready`` and ``/metrics`` is tests/integration/test_role_matrix.py's; here a
scraper's ``metrics`` token reads what the API counted, readiness says why it is not ready, and
every log line a request writes is JSON with the fields a collector indexes, and never a camera
credential, a query string or a token.
"""

from __future__ import annotations

import io
import json
import logging
import os
import signal
import sqlite3
import subprocess
import sys
import urllib.error
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
import yaml
from fastapi.testclient import TestClient
from pydantic import SecretStr

from backend.api.app import create_app
from backend.domain.site import Site
from backend.domain.timestamps import format_time
from backend.logs import JsonFormatter
from backend.sites import default_site
from backend.store import open_store
from backend.store.migrate import upgrade
from backend.store.tokens import open_token_registry
from backend.store.users import open_user_registry
from tests.support.accounts import FAST_ARGON2, PASSWORD, sign_in
from tests.support.live_backend import wait_until
from tests.support.redis_server import free_port

SECRET = "s3cret-camera-pass"
CAMERA_URL = f"rtsp://user:{SECRET}@10.1.2.3:554/Streaming/Channels/101"
PAPER_SHOP = Path(__file__).resolve().parents[2] / "backend" / "sites" / "paper-shop.yaml"
FORGETRACE = str(Path(sys.executable).with_name("forgetrace"))


def site_with_credentials() -> Site:
    """The paper's shop with a password in every camera's source URL."""
    site = default_site()
    cameras = [
        camera.model_copy(update={"source": SecretStr(CAMERA_URL.replace("101", str(n)))})
        for n, camera in enumerate(site.cameras)
    ]
    return site.model_copy(update={"cameras": tuple(cameras)})


@dataclass
class Plant:
    url: str
    client: TestClient
    secrets: dict[str, str]
    lines: io.StringIO

    def log_lines(self) -> list[dict[str, Any]]:
        return [json.loads(line) for line in self.lines.getvalue().splitlines() if line]


@pytest.fixture
def plant(tmp_path: Path) -> Iterator[Plant]:
    url = f"sqlite:///{tmp_path / 'ops.db'}"
    upgrade(url)
    lines = io.StringIO()
    handler = logging.StreamHandler(lines)
    handler.setFormatter(JsonFormatter())
    root = logging.getLogger()
    level = root.level
    root.addHandler(handler)
    root.setLevel(logging.INFO)
    # The test's own HTTP client logs each URL it requests, query and all: it is not the API.
    client_log = logging.getLogger("httpx2")
    client_level = client_log.level
    client_log.setLevel(logging.WARNING)
    try:
        with (
            open_store(url) as store,
            open_token_registry(url) as tokens,
            open_user_registry(url, hasher=FAST_ARGON2) as users,
        ):
            users.add("admin", "admin", PASSWORD)
            secrets = {
                "scraper": tokens.create("prometheus", ["metrics"]).secret,
                "worker": tokens.create("perception", ["ingest"]).secret,
            }
            app = create_app(store, site_with_credentials(), tokens=tokens, users=users)
            with TestClient(app) as client:
                yield Plant(url, client, secrets, lines)
    finally:
        root.removeHandler(handler)
        root.setLevel(level)
        client_log.setLevel(client_level)


def bearer(plant: Plant, who: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {plant.secrets[who]}"}


def registered(workpiece: str, seconds_ago: float) -> dict[str, Any]:
    time = datetime.now(UTC) - timedelta(seconds=seconds_ago)
    return {
        "type": "WorkpieceRegistered",
        "time": format_time(time),
        "workpiece": workpiece,
        "x": 1_000.0,
        "y": 1_000.0,
    }


def scrape(plant: Plant) -> dict[str, float]:
    answer = plant.client.get("/metrics", headers=bearer(plant, "scraper"))
    assert answer.status_code == 200, answer.text
    assert answer.headers["content-type"].startswith("text/plain; version=0.0.4")
    samples: dict[str, float] = {}
    for line in answer.text.splitlines():
        if line and not line.startswith("#"):
            name, _, value = line.rpartition(" ")
            samples[name] = float(value)
    return samples


# -- readiness ------------------------------------------------------------------------------


def test_ready_when_the_store_answers_and_the_projection_has_folded_the_log(plant: Plant) -> None:
    ingested = plant.client.post(
        "/api/ingest/facts",
        json={"facts": [registered("WP-1", 3.0)]},
        headers=bearer(plant, "worker"),
    )
    assert ingested.status_code == 200, ingested.text

    answer = plant.client.get("/api/ready")

    assert answer.status_code == 200, answer.text
    assert answer.json() == {"status": "ready", "head": 1, "folded": 1}


def test_not_ready_names_a_schema_at_another_revision(plant: Plant) -> None:
    database = plant.url.removeprefix("sqlite:///")
    with sqlite3.connect(database) as connection:
        connection.execute("UPDATE alembic_version SET version_num = '0001'")

    answer = plant.client.get("/api/ready")

    assert answer.status_code == 503
    assert answer.headers["retry-after"] == "5"
    body = answer.json()
    assert body["status"] == "not ready"
    assert "revision" in body["reason"]
    assert "forgetrace db upgrade" in body["reason"]
    assert plant.client.get("/api/health").status_code == 200  # alive, only not ready


def test_not_ready_while_the_projection_does_not_run(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'idle.db'}"
    upgrade(url)
    with open_store(url) as store:
        # Without entering the client the app's lifespan never starts the projection.
        client = TestClient(create_app(store, default_site()))

        answer = client.get("/api/ready")

    assert answer.status_code == 503
    assert "live projection is not running" in answer.json()["reason"]


# -- metrics --------------------------------------------------------------------------------


def test_metrics_count_appends_by_type_ingest_lag_positions_and_requests(plant: Plant) -> None:
    batch = {"facts": [registered("WP-1", 4.0), registered("WP-2", 4.0)]}
    for _ in range(2):  # the resend appends nothing and counts nothing
        plant.client.post("/api/ingest/facts", json=batch, headers=bearer(plant, "worker"))
    plant.client.get("/api/ready")
    admin = TestClient(plant.client.app)
    sign_in(admin, "admin")
    assert admin.get("/api/cranes/crane-1/trajectory").status_code == 200

    samples = scrape(plant)

    assert samples['forgetrace_events_appended_total{type="WorkpieceRegistered"}'] == 2
    assert samples['forgetrace_ingest_batches_total{outcome="appended"}'] == 2
    assert samples["forgetrace_ingest_lag_seconds_count"] == 2
    assert 8.0 <= samples["forgetrace_ingest_lag_seconds_sum"] < 60.0
    assert samples['forgetrace_ingest_lag_seconds_bucket{le="2.5"}'] == 0
    assert samples['forgetrace_ingest_lag_seconds_bucket{le="5.0"}'] == 2
    assert samples["forgetrace_log_head"] == 2
    assert samples["forgetrace_projection_position"] == 2
    assert samples["forgetrace_live_clients"] == 0
    ingest = 'method="POST",route="/api/ingest/facts",status="200"'
    assert samples[f"forgetrace_http_requests_total{{{ingest}}}"] == 2
    # By route template: a crane's name is not a label value.
    trajectory = 'method="GET",route="/api/cranes/{crane}/trajectory",status="200"'
    assert samples[f"forgetrace_http_requests_total{{{trajectory}}}"] == 1
    timed = 'forgetrace_http_request_duration_seconds_count{method="GET",route="/api/ready"}'
    assert samples[timed] == 1
    assert not any("crane-1" in name for name in samples)


def test_metrics_refuse_tokens_without_the_metrics_scope(plant: Plant) -> None:
    assert plant.client.get("/metrics").status_code == 401
    assert plant.client.get("/metrics", headers=bearer(plant, "worker")).status_code == 403


# -- the request log ------------------------------------------------------------------------


def test_each_request_writes_one_json_line_without_query_or_credentials(plant: Plant) -> None:
    admin = TestClient(plant.client.app)
    sign_in(admin, "admin")
    plant.client.get("/api/events?after=0&limit=5", headers=bearer(plant, "scraper"))
    assert admin.get("/api/events", params={"after": 0, "limit": 5}).status_code == 200
    assert admin.get("/api/site").status_code == 200
    plant.client.post(
        "/api/ingest/facts",
        json={"facts": [registered("WP-1", 1.0)]},
        headers=bearer(plant, "worker"),
    )
    plant.client.get("/nowhere?token=leaked-query")
    logging.getLogger("workers.sources").warning("camera %s: reconnecting", CAMERA_URL)

    lines = plant.log_lines()
    requests = [line for line in lines if line["logger"] == "forgetrace.request"]

    for line in lines:
        assert {"time", "level", "logger", "message"} <= set(line)
        datetime.fromisoformat(line["time"])
    for line in requests:
        assert {"method", "route", "status", "duration_ms"} <= set(line)
        assert isinstance(line["status"], int)
        assert isinstance(line["duration_ms"], float)
    routes = [(line["method"], line["route"], line["status"]) for line in requests]
    assert ("GET", "/api/events", 200) in routes
    assert ("GET", "/api/events", 403) in routes
    assert ("GET", "/api/site", 200) in routes
    assert ("POST", "/api/ingest/facts", 200) in routes
    assert ("GET", "<unmatched>", 404) in routes
    text = plant.lines.getvalue()
    assert "rtsp://*:*@10.1.2.3" in text  # the camera's own log line, redacted
    for leak in (SECRET, "user:", "limit=5", "leaked-query", *plant.secrets.values(), PASSWORD):
        assert leak not in text, f"{leak!r} was logged"


# -- forgetrace serve -----------------------------------------------------------------------


def test_serve_writes_json_lines_and_never_the_cameras_credentials(tmp_path: Path) -> None:
    site_file = tmp_path / "site.yaml"
    document = yaml.safe_load(PAPER_SHOP.read_text())
    for camera in document["cameras"]:
        camera["source"] = CAMERA_URL
    site_file.write_text(yaml.safe_dump(document, sort_keys=False))
    url = f"sqlite:///{tmp_path / 'served.db'}"
    upgrade(url)
    port = free_port()
    env = {**os.environ, "FORGETRACE_DATABASE_URL": url, "FORGETRACE_SITE": str(site_file)}
    stderr = tmp_path / "stderr.log"
    with stderr.open("w") as errors:
        server = subprocess.Popen(
            [FORGETRACE, "serve", "--port", str(port), "--log-format", "json"],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=errors,
        )
        try:
            base = f"http://127.0.0.1:{port}"
            wait_until(lambda: _answers(f"{base}/api/health"), "serve answering", 60.0)
            assert _status(f"{base}/api/ready") == 200
            assert _status(f"{base}/api/events?after=0&token=in-a-query") == 401
            assert _status(f"{base}/api/site") == 401
        finally:
            server.send_signal(signal.SIGTERM)  # what `docker compose stop` sends
            server.wait(timeout=30)

    text = stderr.read_text()
    lines = [json.loads(line) for line in text.splitlines()]
    requests = [line for line in lines if line["logger"] == "forgetrace.request"]
    assert {"method": "GET", "route": "/api/events", "status": 401} in [
        {key: line[key] for key in ("method", "route", "status")} for line in requests
    ]
    assert all(isinstance(line["duration_ms"], float) for line in requests)
    assert any(line["logger"].startswith("uvicorn") for line in lines)
    for leak in (SECRET, "in-a-query", "user:"):
        assert leak not in text


def _status(url: str) -> int:
    try:
        with urllib.request.urlopen(url, timeout=5) as answer:
            status: int = answer.status
            return status
    except urllib.error.HTTPError as refused:
        return refused.code


def _answers(url: str) -> bool:
    try:
        return _status(url) == 200
    except OSError:
        return False
