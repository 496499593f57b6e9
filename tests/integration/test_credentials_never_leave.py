"""No camera credential leaves the API: every GET route, answered to each role, and every log
line written meanwhile, is searched for the password of a site whose cameras have one.

The site's sources carry the password, and a worker reports a camera error quoting the full
URL (as a worker built elsewhere might). Routes come from the role matrix, so a new GET route
is searched as soon as it has a rule there.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from pydantic import SecretStr

from backend.api.app import create_app
from backend.domain.site import Site
from backend.sites import default_site
from backend.store import open_store
from backend.store.migrate import upgrade
from backend.store.tokens import open_token_registry
from backend.store.users import ROLES, open_user_registry
from tests.integration.test_role_matrix import PATHS, ROUTES, SEEDS
from tests.support.accounts import FAST_ARGON2, PASSWORD, sign_in

PASSWORD_OF_THE_CAMERAS = "Kr4n-s3cret-cam"
GETS = sorted(path for method, path in ROUTES if method == "GET" and path != "/api/live")


def site_with_passwords() -> Site:
    site = default_site()
    cameras = tuple(
        camera.model_copy(
            update={
                "source": SecretStr(f"rtsp://admin:{PASSWORD_OF_THE_CAMERAS}@10.0.0.{n}/stream")
            }
        )
        for n, camera in enumerate(site.cameras, start=1)
    )
    return site.model_copy(update={"cameras": cameras})


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[FastAPI]:
    url = f"sqlite:///{tmp_path_factory.mktemp('leak') / 'leak.db'}"
    upgrade(url)
    with (
        open_store(url) as store,
        open_token_registry(url) as tokens,
        open_user_registry(url, hasher=FAST_ARGON2) as users,
    ):
        for role in ROLES:
            users.add(role, role, PASSWORD)
        store.append(SEEDS)
        worker = {"Authorization": f"Bearer {tokens.create('site', ['ingest']).secret}"}
        shipped = create_app(store, site_with_passwords(), tokens=tokens, users=users)
        with TestClient(shipped) as http:
            error = f"open rtsp://admin:{PASSWORD_OF_THE_CAMERAS}@10.0.0.2/stream: timed out"
            report = {
                "camera": "c2",
                "state": "down",
                "fps": 0.0,
                "frames_received": 0,
                "reconnects": 4,
                "last_error": error,
            }
            answer = http.post("/api/ingest/cameras", json={"cameras": [report]}, headers=worker)
            assert answer.status_code == 200, answer.text
            yield shipped


@pytest.mark.parametrize("role", ROLES)
def test_no_answer_to_anyone_holds_a_camera_password(
    app: FastAPI, role: str, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.DEBUG)
    http = TestClient(app)  # no `with`: the module's client runs the app's lifespan once
    sign_in(http, role)
    answers = {path: http.get(PATHS.get(("GET", path), path)) for path in GETS}

    for path, answer in answers.items():
        assert answer.status_code < 500, f"{path}: {answer.status_code}"
        assert PASSWORD_OF_THE_CAMERAS.encode() not in answer.content, path
        assert PASSWORD_OF_THE_CAMERAS not in str(answer.headers), path
    assert answers["/api/site"].json()["cameras"][0]["source"] == "redacted"
    assert "rtsp://*:*@10.0.0.2" in answers["/api/cameras"].text  # said, without the password
    assert not [r for r in caplog.records if PASSWORD_OF_THE_CAMERAS in r.getMessage()]
