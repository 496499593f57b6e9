"""The role matrix: every route of the API against everyone who might call it.

``ROUTES`` holds, for each route of ``create_app``, the answer designed for an anonymous
caller, a user of each role (signed in by cookie, sending the session's CSRF token as a real
page does) and the two kinds of machine (an ``ingest`` token, an ``export`` token). The app's
routes are enumerated: a route missing from the table fails, so a new endpoint cannot ship
without a rule, and a rule for a route that is gone fails too.

``PERMISSIONS`` does the same for the rules of backend/api/roles.py themselves, on probe routes,
so that permissions whose routes do not exist yet (exports, administration) are held
to their design already.
"""

from __future__ import annotations

from collections.abc import Iterator
from datetime import UTC, datetime
from typing import Any

import pytest
from fastapi import APIRouter, Depends, FastAPI
from fastapi.routing import iter_route_contexts
from fastapi.testclient import TestClient

from backend.api.app import create_app
from backend.api.roles import Permission, require
from backend.camera_board import CameraFrame
from backend.domain.events import CraneFailed, Fact, WorkpieceRegistered
from backend.sites import default_site
from backend.store import open_store
from backend.store.evidence import Keyframe, evidence_beside
from backend.store.migrate import upgrade
from backend.store.tokens import open_token_registry
from backend.store.users import ROLES, open_user_registry
from tests.support.accounts import FAST_ARGON2, PASSWORD, sign_in

Endpoint = tuple[str, str]
JPEG = b"\xff\xd8\xff\xe0 a frame \xff\xd9"
"""Start and end markers are all the API checks of a frame."""
SEEDED_AT = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)
PRINCIPALS = ("anonymous", *ROLES, "worker", "exporter")
TOKEN_SCOPES = {"worker": "ingest", "exporter": "export"}

# fmt: off
ROUTES: dict[Endpoint, tuple[int, ...]] = {
    #                               anonymous viewer operator manager admin worker exporter
    ("GET",    "/api/health"):           (200,  200,   200,    200,  200,  200,  200),
    # Readiness is public like health: a load balancer or compose healthcheck has no account.
    ("GET",    "/api/ready"):            (200,  200,   200,    200,  200,  200,  200),
    # Metrics: an admin, or a scraper's `metrics` token (tests/integration/test_operations.py).
    ("GET",    "/metrics"):              (401,  403,   403,    403,  200,  403,  403),
    ("GET",    "/openapi.json"):         (200,  200,   200,    200,  200,  200,  200),
    ("POST",   "/api/session"):          (200,  200,   200,    200,  200,  200,  200),
    ("GET",    "/api/session"):          (401,  200,   200,    200,  200,  403,  403),
    ("DELETE", "/api/session"):          (401,  204,   204,    204,  204,  403,  403),
    ("GET",    "/api/state"):            (401,  200,   200,    200,  200,  403,  403),
    ("GET",    "/api/site"):             (401,  200,   200,    200,  200,  403,  403),
    ("GET",    "/api/events"):           (401,  200,   200,    200,  200,  403,  403),
    ("POST",   "/api/ingest/facts"):     (401,  401,   401,    401,  401,  200,  403),
    ("POST",   "/api/ingest/telemetry"): (401,  401,   401,    401,  401,  200,  403),
    # What each crane holds, for the pipeline's reach-in rule: a worker's token only.
    ("GET",    "/api/ingest/cranes"):    (401,  401,   401,    401,  401,  200,  403),
    ("POST",   "/api/ingest/cameras"):   (401,  401,   401,    401,  401,  200,  403),
    ("POST",   "/api/ingest/cameras/{camera}/frame"): (401, 401, 401, 401, 401, 204, 403),
    ("GET",    "/api/cameras"):          (401,  200,   200,    200,  200,  403,  403),
    ("GET",    "/api/cameras/{camera}/frame"): (401, 200,  200,    200,  200,  403,  403),
    ("POST",   "/api/ingest/evidence"):  (401,  401,   401,    401,  401,  200,  403),
    ("GET",    "/api/events/{event_id}/evidence"): (401, 200, 200, 200,  200,  403,  403),
    ("GET",    "/api/events/{event_id}/evidence/{camera}/{kind}"):
                                              (401,  200,   200,    200,  200,  403,  403),
    # Commands answer 409 to whoever may send them: SEEDS makes each one refused by the FSM,
    # so the answer does not depend on which caller the matrix tries first.
    ("POST",   "/api/commands/register"):  (401, 403,  409,    409,  409,  403,  403),
    ("POST",   "/api/commands/dispatch"):  (401, 403,  409,    409,  409,  403,  403),
    ("POST",   "/api/commands/fail"):      (401, 403,  409,    409,  409,  403,  403),
    ("POST",   "/api/commands/recover"):   (401, 403,  409,    409,  409,  403,  403),
    ("GET",    "/api/cranes/{crane}/suggestions"): (401, 200, 200, 200, 200, 403,  403),
    ("GET",    "/api/workpieces/{workpiece}/history"): (401, 200, 200, 200, 200, 403, 403),
    ("GET",    "/api/cranes/{crane}/trajectory"):  (401, 200,  200,    200,  200,  403,  403),
    ("GET",    "/api/live"):                       (401, 200,  200,    200,  200,  403,  403),
    ("GET",    "/api/analytics/residences"):   (401, 200,  200,    200,  200,  403,  403),
    ("GET",    "/api/analytics/utilization"):  (401, 200,  200,    200,  200,  403,  403),
    # Exports: managers and admins, and a script with an `export` token; never a viewer.
    ("GET",    "/api/exports/utilization.csv"):  (401, 403, 403,   200,  200,  403,  200),
    ("GET",    "/api/exports/utilization.xlsx"): (401, 403, 403,   200,  200,  403,  200),
    ("GET",    "/api/exports/utilization.pdf"):  (401, 403, 403,   200,  200,  403,  200),
    ("GET",    "/api/exports/residences.csv"):   (401, 403, 403,   200,  200,  403,  200),
    ("GET",    "/api/exports/residences.xlsx"):  (401, 403, 403,   200,  200,  403,  200),
    ("GET",    "/api/exports/residences.pdf"):   (401, 403, 403,   200,  200,  403,  200),
}

PERMISSIONS: dict[Permission, tuple[int, ...]] = {
    #                          anonymous viewer operator manager admin worker exporter
    Permission.READ:                (401,  200,   200,    200,  200,  403,  403),
    Permission.OWN_SESSION:         (401,  200,   200,    200,  200,  403,  403),
    Permission.COMMAND:             (401,  403,   200,    200,  200,  403,  403),
    Permission.EXPORT:              (401,  403,   403,    200,  200,  403,  200),
    Permission.ADMINISTER:          (401,  403,   403,    403,  200,  403,  403),
    Permission.MONITOR:             (401,  403,   403,    403,  200,  403,  403),
    Permission.INGEST:              (401,  403,   403,    403,  403,  200,  403),
}
# fmt: on

REQUESTS: dict[Endpoint, dict[str, Any]] = {
    # Login is public: anyone may try, with somebody's right password here.
    ("POST", "/api/session"): {"json": {"username": "login-check", "password": PASSWORD}},
    ("POST", "/api/ingest/facts"): {"json": {"facts": []}},
    ("POST", "/api/ingest/telemetry"): {"json": {"positions": []}},
    ("POST", "/api/ingest/cameras"): {"json": {"cameras": []}},
    ("POST", "/api/ingest/evidence"): {"json": {"evidence": []}},
    ("POST", "/api/ingest/cameras/{camera}/frame"): {
        "params": {"time": "2024-10-01T06:00:00Z"},
        "content": JPEG,
        "headers": {"Content-Type": "image/jpeg"},
    },
    ("POST", "/api/commands/register"): {
        "json": {"workpiece": "WP-M1", "x": 1_000.0, "y": 1_000.0, "reason": "r", "based_on": 2}
    },
    ("POST", "/api/commands/dispatch"): {
        "json": {"workpiece": "WP-none", "reason": "r", "based_on": 2}
    },
    ("POST", "/api/commands/fail"): {"json": {"crane": "crane-2", "reason": "r", "based_on": 2}},
    ("POST", "/api/commands/recover"): {
        "json": {"crane": "crane-1", "to": "idle", "reason": "r", "based_on": 2}
    },
}
"""What each route is sent, where an empty request would be refused as invalid."""

PATHS: dict[Endpoint, str] = {
    ("GET", "/api/cranes/{crane}/suggestions"): "/api/cranes/crane-2/suggestions",
    ("GET", "/api/workpieces/{workpiece}/history"): "/api/workpieces/WP-M1/history",
    ("GET", "/api/cranes/{crane}/trajectory"): "/api/cranes/crane-1/trajectory",
    ("POST", "/api/ingest/cameras/{camera}/frame"): "/api/ingest/cameras/c1/frame",
    ("GET", "/api/cameras/{camera}/frame"): "/api/cameras/c2/frame",
    ("GET", "/api/events/{event_id}/evidence"): "/api/events/ev-1/evidence",
    ("GET", "/api/events/{event_id}/evidence/{camera}/{kind}"): "/api/events/ev-1/evidence/c1/crop",
}
"""The path each route with parameters is called at."""

SEEDS: list[Fact] = [
    WorkpieceRegistered(time=SEEDED_AT, workpiece="WP-M1", x=1_000.0, y=1_000.0),
    CraneFailed(time=SEEDED_AT, crane="crane-2", reason="the matrix needs a crane in Error"),
]
"""The log the matrix runs on: WP-M1 is registered (registering it again is refused), crane-2
is in Error (failing it again is refused), crane-1 is Idle (recovering it is refused)."""


def app_routes(app: FastAPI) -> set[Endpoint]:
    found: set[Endpoint] = set()
    for route in iter_route_contexts(app.routes):
        path, methods = route.path, route.methods
        # A mount or a websocket has no methods: the matrix has no way to call it yet.
        assert path is not None, f"a route of unknown kind: {route!r}"
        assert methods, f"a route of unknown kind: {route!r}"
        found.update((method, path) for method in methods if method != "HEAD")
    return found


class Callers:
    """Everyone the matrix calls as, on one app: fresh clients, signed in as they need."""

    def __init__(self, app: FastAPI, secrets: dict[str, str]) -> None:
        self.app, self.secrets = app, secrets

    def client(self, principal: str) -> tuple[TestClient, dict[str, str]]:
        client = TestClient(self.app)
        if principal in ROLES:
            return client, sign_in(client, principal)
        if principal in TOKEN_SCOPES:
            return client, {"Authorization": f"Bearer {self.secrets[principal]}"}
        return client, {}


@pytest.fixture(scope="module")
def database_url(tmp_path_factory: pytest.TempPathFactory) -> str:
    url = f"sqlite:///{tmp_path_factory.mktemp('matrix') / 'matrix.db'}"
    upgrade(url)
    return url


@pytest.fixture(scope="module")
def apps(database_url: str) -> Iterator[tuple[FastAPI, FastAPI, dict[str, str]]]:
    """The app as shipped, the same app with one probe route per permission, token secrets."""
    with (
        open_store(database_url) as store,
        open_token_registry(database_url) as tokens,
        open_user_registry(database_url, hasher=FAST_ARGON2) as users,
    ):
        for role in ROLES:
            users.add(role, role, PASSWORD)
        users.add("login-check", "viewer", PASSWORD)
        secrets = {
            principal: tokens.create(principal, [scope]).secret
            for principal, scope in TOKEN_SCOPES.items()
        }
        store.append(SEEDS)
        shipped = create_app(store, default_site(), tokens=tokens, users=users)
        shipped.state.cameras.show_frame("c2", CameraFrame(SEEDED_AT, JPEG))  # readers get 200
        evidence_beside(store).put([Keyframe("ev-1", "c1", "crop", SEEDED_AT, JPEG)])
        # The live stream ends at once here: the matrix reads whole answers.
        shipped.state.live.max_stream_s = 0.0
        probed = create_app(store, default_site(), tokens=tokens, users=users)
        probed.include_router(probe_router())
        with TestClient(shipped), TestClient(probed):  # run both apps' lifespans
            yield shipped, probed, secrets


def probe_router() -> APIRouter:
    router = APIRouter(prefix="/probe")
    for permission in Permission:

        def done() -> dict[str, str]:
            return {"done": "yes"}

        router.add_api_route(
            f"/{permission.value}",
            done,
            methods=["POST"],
            dependencies=[Depends(require(permission))],
            name=f"probe-{permission.value}",
        )
    return router


def test_every_route_of_the_app_has_a_row_in_the_matrix(
    apps: tuple[FastAPI, FastAPI, dict[str, str]],
) -> None:
    shipped, _, _ = apps
    routes = app_routes(shipped)

    missing = sorted(routes - set(ROUTES))
    gone = sorted(set(ROUTES) - routes)

    assert not missing, f"routes without a rule in ROUTES: {missing}"
    assert not gone, f"ROUTES has rows for routes the app no longer has: {gone}"


def test_a_new_route_without_a_rule_would_be_caught(
    apps: tuple[FastAPI, FastAPI, dict[str, str]],
) -> None:
    _, probed, _ = apps

    assert {("POST", f"/probe/{p.value}") for p in Permission} <= app_routes(probed) - set(ROUTES)


def test_every_permission_has_a_row_in_the_matrix() -> None:
    assert set(PERMISSIONS) == set(Permission)


@pytest.mark.parametrize("principal", PRINCIPALS)
@pytest.mark.parametrize("endpoint", list(ROUTES), ids=" ".join)
def test_each_route_answers_each_caller_as_designed(
    apps: tuple[FastAPI, FastAPI, dict[str, str]], endpoint: Endpoint, principal: str
) -> None:
    shipped, _, secrets = apps
    client, headers = Callers(shipped, secrets).client(principal)
    method, path = endpoint

    url = PATHS.get(endpoint, path)
    sent = dict(REQUESTS.get(endpoint, {}))
    headers = {**headers, **sent.pop("headers", {})}
    answer = client.request(method, url, headers=headers, **sent)

    expected = ROUTES[endpoint][PRINCIPALS.index(principal)]
    assert answer.status_code == expected, answer.text
    if expected == 401:
        assert "www-authenticate" in answer.headers


@pytest.mark.parametrize("principal", PRINCIPALS)
@pytest.mark.parametrize("permission", list(PERMISSIONS), ids=str)
def test_each_permission_is_granted_as_designed(
    apps: tuple[FastAPI, FastAPI, dict[str, str]], permission: Permission, principal: str
) -> None:
    _, probed, secrets = apps
    client, headers = Callers(probed, secrets).client(principal)

    answer = client.post(f"/probe/{permission.value}", headers=headers)

    assert answer.status_code == PERMISSIONS[permission][PRINCIPALS.index(principal)], answer.text
