"""Signing in and out of the API (backend/api/sessions.py, roles.py, csrf.py, headers.py).

What a plant may rely on: the session cookie is out of scripts' and other sites' reach; every
login is a new session; a logout, a disabled account, half an hour without a request or twelve
hours in all end a session on the server, whatever the browser keeps; a request that changes
something without the session's CSRF token is refused; a password guesser is slowed down
without locking the real user out; failed logins do not tell which usernames exist; and every
answer carries the security headers.

The API decides all of this before the store is asked, so SQLite is enough here; the registry
itself is tested on both engines in tests/integration/store/test_users.py. Time is a
``ShopClock`` moved by the tests: no sleeps.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import httpx2
import pytest
from fastapi import APIRouter, Depends, FastAPI
from fastapi.testclient import TestClient

from backend.api.app import create_app
from backend.api.csrf import CSRF_HEADER
from backend.api.headers import CONTENT_SECURITY_POLICY
from backend.api.login_limit import LoginLimiter, LoginLimits
from backend.api.roles import SESSION_COOKIE, Permission, require
from backend.sites import default_site
from backend.store import EventStore, open_store
from backend.store.migrate import upgrade
from backend.store.tokens import TokenRegistry, open_token_registry
from backend.store.users import SessionPolicy, UserRegistry, open_user_registry
from tests.support.accounts import FAST_ARGON2, PASSWORD, ShopClock, sign_in

POLICY = SessionPolicy(idle_timeout_s=30 * 60, absolute_timeout_s=12 * 3600)
LIMITS = LoginLimits(free_failures=5, first_delay_s=30, max_delay_s=900)
ATTACKER = ("10.0.0.66", 40000)
ANNAS_TERMINAL = ("10.0.0.12", 40000)


@pytest.fixture
def database_url(tmp_path: Path) -> str:
    url = f"sqlite:///{tmp_path}/sessions.db"
    upgrade(url)
    return url


@pytest.fixture
def clock() -> ShopClock:
    return ShopClock()


@pytest.fixture
def users(database_url: str, clock: ShopClock) -> Iterator[UserRegistry]:
    with open_user_registry(database_url, clock=clock, policy=POLICY, hasher=FAST_ARGON2) as found:
        found.add("anna", "operator", PASSWORD)
        yield found


@pytest.fixture
def tokens(database_url: str) -> Iterator[TokenRegistry]:
    with open_token_registry(database_url) as registry:
        yield registry


@pytest.fixture
def store(database_url: str) -> Iterator[EventStore]:
    with open_store(database_url) as opened:
        yield opened


@pytest.fixture
def app(store: EventStore, users: UserRegistry, tokens: TokenRegistry, clock: ShopClock) -> FastAPI:
    built = create_app(
        store,
        default_site(),
        tokens=tokens,
        users=users,
        login_limiter=LoginLimiter(LIMITS, clock=clock.monotonic),
    )
    # Commands and exports have no routes yet: these stand in for them.
    probe = APIRouter(prefix="/probe")

    @probe.post("/command", dependencies=[Depends(require(Permission.COMMAND))])
    def command() -> dict[str, bool]:
        return {"done": True}

    @probe.post("/export", dependencies=[Depends(require(Permission.EXPORT))])
    def export() -> dict[str, bool]:
        return {"done": True}

    built.include_router(probe)
    return built


@pytest.fixture
def client(app: FastAPI) -> Iterator[TestClient]:
    with TestClient(app, client=ANNAS_TERMINAL) as client:
        yield client


def browser(app: FastAPI, address: tuple[str, int] = ANNAS_TERMINAL, **options: str) -> TestClient:
    """Another browser on the same API (its own cookie jar, its own address)."""
    return TestClient(app, client=address, **options)  # type: ignore[arg-type]


def log_in(client: TestClient, username: str = "anna", password: str = PASSWORD) -> httpx2.Response:
    return client.post("/api/session", json={"username": username, "password": password})


def with_cookie(app: FastAPI, secret: str) -> TestClient:
    """A browser that presents ``secret`` as its session cookie (a replayed or stale one)."""
    replay = browser(app)
    replay.cookies.set(SESSION_COOKIE, secret)
    return replay


# -- the cookie -------------------------------------------------------------------------------


def test_login_sets_an_httponly_samesite_strict_cookie_for_the_whole_site(
    client: TestClient,
) -> None:
    answer = client.post("/api/session", json={"username": "anna", "password": PASSWORD})

    assert answer.status_code == 200
    cookie = answer.headers["set-cookie"]
    attributes = {part.strip().split("=")[0].lower() for part in cookie.split(";")[1:]}
    assert cookie.startswith(f"{SESSION_COOKIE}=")
    assert {"httponly", "samesite", "path", "max-age"} <= attributes
    assert "SameSite=strict" in cookie
    assert "Path=/;" in cookie or cookie.endswith("Path=/")
    assert f"Max-Age={int(POLICY.absolute_timeout_s)}" in cookie
    assert "secure" not in attributes  # plain HTTP on loopback: the browser would drop it


def test_over_https_the_cookie_is_secure(app: FastAPI) -> None:
    answer = log_in(browser(app, base_url="https://forgetrace.plant"))

    assert "; Secure" in answer.headers["set-cookie"]


def test_login_answers_who_signed_in_and_the_sessions_csrf_token(
    client: TestClient, clock: ShopClock
) -> None:
    signed_in = client.post("/api/session", json={"username": "Anna", "password": PASSWORD})
    again = client.get("/api/session")

    body = signed_in.json()
    assert (body["username"], body["role"], body["idle_timeout_s"]) == ("anna", "operator", 1800)
    assert body["expires"] == "2024-10-01T18:00:00.000Z"
    assert again.status_code == 200
    assert again.json() == body  # a reloaded page gets the same token back
    assert signed_in.headers["cache-control"] == again.headers["cache-control"] == "no-store"
    assert SESSION_COOKIE not in signed_in.text  # the secret is only in the cookie


# -- rotation and ending ----------------------------------------------------------------------


def test_every_login_is_a_new_session_and_the_one_presented_ends(
    client: TestClient, app: FastAPI
) -> None:
    first = log_in(client).cookies[SESSION_COOKIE]
    second = log_in(client).cookies[SESSION_COOKIE]

    assert first != second
    assert with_cookie(app, first).get("/api/session").status_code == 401
    assert with_cookie(app, second).get("/api/session").status_code == 200


def test_a_login_elsewhere_leaves_the_other_browsers_session_alone(
    client: TestClient, app: FastAPI
) -> None:
    sign_in(client, "anna")
    office = browser(app)
    sign_in(office, "anna")

    assert client.get("/api/session").status_code == 200
    assert office.get("/api/session").status_code == 200


def test_logout_ends_the_session_on_the_server_not_just_in_the_browser(
    client: TestClient, app: FastAPI
) -> None:
    headers = sign_in(client, "anna")
    secret = client.cookies[SESSION_COOKIE]

    answer = client.delete("/api/session", headers=headers)

    assert answer.status_code == 204
    assert "Max-Age=0" in answer.headers["set-cookie"]
    replayed = with_cookie(app, secret)
    assert replayed.get("/api/session").status_code == 401
    assert replayed.get("/api/state").status_code == 401


def test_disabling_a_user_ends_their_sessions_at_once(
    client: TestClient, app: FastAPI, users: UserRegistry
) -> None:
    sign_in(client, "anna")
    office = browser(app)
    sign_in(office, "anna")

    users.disable("anna")

    assert client.get("/api/state").status_code == 401
    assert office.get("/api/session").status_code == 401
    assert log_in(browser(app)).status_code == 401


def test_a_session_ends_after_half_an_hour_without_requests(
    client: TestClient, clock: ShopClock
) -> None:
    sign_in(client, "anna")

    clock.advance(29 * 60)
    assert client.get("/api/state").status_code == 200
    clock.advance(29 * 60)  # 58 minutes after login, but 29 after the last request
    assert client.get("/api/state").status_code == 200
    clock.advance(30 * 60)

    answer = client.get("/api/state")
    assert answer.status_code == 401
    assert "sign in again" in answer.json()["detail"]


def test_a_session_ends_twelve_hours_after_login_however_busy(
    client: TestClient, clock: ShopClock
) -> None:
    sign_in(client, "anna")

    for _ in range(12 * 4 - 1):  # a request every quarter of an hour, for 11 h 45 min
        clock.advance(15 * 60)
        assert client.get("/api/state").status_code == 200
    clock.advance(15 * 60)

    assert client.get("/api/state").status_code == 401


# -- CSRF -------------------------------------------------------------------------------------


def test_a_cross_origin_post_with_the_cookie_but_without_the_token_is_refused(
    client: TestClient,
) -> None:
    sign_in(client, "anna")
    # What a page on another site can make the browser send: the cookie, an Origin, no header.
    evil = {"Origin": "https://evil.example"}

    missing = client.post("/probe/command", headers=evil)
    forged = client.post("/probe/command", headers={**evil, CSRF_HEADER: "guessed"})

    assert missing.status_code == forged.status_code == 403
    assert CSRF_HEADER in missing.json()["detail"]
    assert "missing" in missing.json()["detail"]
    assert "does not match" in forged.json()["detail"]


def test_logout_is_a_change_too_and_needs_the_token(client: TestClient) -> None:
    sign_in(client, "anna")

    assert client.delete("/api/session").status_code == 403
    assert client.get("/api/session").status_code == 200  # still signed in


def test_with_the_sessions_token_the_same_post_goes_through(client: TestClient) -> None:
    headers = sign_in(client, "anna")

    assert client.post("/probe/command", headers=headers).json() == {"done": True}


def test_another_sessions_token_does_not_fit(client: TestClient, app: FastAPI) -> None:
    sign_in(client, "anna")
    other = sign_in(browser(app), "anna")

    assert client.post("/probe/command", headers=other).status_code == 403


def test_requests_with_an_api_token_need_no_csrf_token(
    client: TestClient, tokens: TokenRegistry
) -> None:
    secret = tokens.create("monthly-report", ["export"]).secret

    answer = client.post("/probe/export", headers={"Authorization": f"Bearer {secret}"})

    assert answer.json() == {"done": True}


def test_a_form_cannot_sign_anyone_in(client: TestClient) -> None:
    # An HTML form on another site can post urlencoded or text/plain bodies, never JSON.
    answer = client.post(
        "/api/session",
        content=f"username=anna&password={PASSWORD}",
        headers={"Content-Type": "application/x-www-form-urlencoded"},
    )

    assert answer.status_code == 422
    assert SESSION_COOKIE not in answer.headers.get("set-cookie", "")


# -- brute force ------------------------------------------------------------------------------


def test_five_failures_from_one_address_make_it_wait_while_anna_signs_in_from_hers(
    app: FastAPI, clock: ShopClock
) -> None:
    attacker = browser(app, address=ATTACKER)
    for _ in range(5):
        assert log_in(attacker, password="guess").status_code == 401

    locked = log_in(attacker)  # even the right password is not checked now
    anna = log_in(browser(app, address=ANNAS_TERMINAL))

    assert locked.status_code == 429
    assert locked.headers["retry-after"] == "30"
    assert SESSION_COOKIE not in locked.headers.get("set-cookie", "")
    assert anna.status_code == 200

    clock.advance(30)
    assert log_in(attacker, password="guess").status_code == 401
    again = log_in(attacker, password="guess")
    assert again.status_code == 429
    assert again.headers["retry-after"] == "60"


def test_a_successful_login_forgives_earlier_typos(client: TestClient) -> None:
    for _ in range(4):
        log_in(client, password="typo")
    assert log_in(client).status_code == 200

    for _ in range(4):
        assert log_in(client, password="typo").status_code == 401
    assert log_in(client).status_code == 200


def test_unknown_usernames_are_slowed_down_alike(app: FastAPI) -> None:
    attacker = browser(app, address=ATTACKER)
    for _ in range(5):
        log_in(attacker, username="nobody", password="guess")

    assert log_in(attacker, username="nobody").status_code == 429


# -- no user enumeration ----------------------------------------------------------------------


def test_wrong_password_unknown_user_and_disabled_account_get_the_same_answer(
    app: FastAPI, users: UserRegistry
) -> None:
    users.add("piotr", "viewer", PASSWORD)
    users.disable("piotr")

    answers = [
        log_in(browser(app), "anna", "not her password"),
        log_in(browser(app), "nobody", PASSWORD),
        log_in(browser(app), "piotr", PASSWORD),
    ]

    seen = {(a.status_code, a.text, a.headers["www-authenticate"]) for a in answers}
    assert len(seen) == 1
    ((status, text, _),) = seen
    assert status == 401
    assert "username or password is wrong" in text


def test_without_a_user_registry_nobody_signs_in(store: EventStore) -> None:
    with TestClient(create_app(store, default_site())) as client:
        assert log_in(client).status_code == 401
        assert client.get("/api/state").status_code == 401


# -- security headers -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("method", "path", "status"),
    [
        ("GET", "/api/health", 200),
        ("GET", "/openapi.json", 200),
        ("GET", "/api/state", 401),
        ("GET", "/nowhere", 404),
        ("GET", "/api/events?limit=0", 401),
        ("POST", "/api/session", 422),
        ("POST", "/api/ingest/facts", 401),
    ],
)
def test_every_answer_carries_the_security_headers(
    client: TestClient, method: str, path: str, status: int
) -> None:
    answer = client.request(method, path)

    assert answer.status_code == status
    assert answer.headers["content-security-policy"] == CONTENT_SECURITY_POLICY
    for directive in ("default-src 'self'", "frame-ancestors 'none'", "object-src 'none'"):
        assert directive in CONTENT_SECURITY_POLICY
    assert answer.headers["x-content-type-options"] == "nosniff"
    assert answer.headers["x-frame-options"] == "DENY"
    assert answer.headers["referrer-policy"] == "no-referrer"
    assert "strict-transport-security" not in answer.headers


def test_over_https_browsers_are_told_to_keep_to_it(app: FastAPI) -> None:
    answer = browser(app, base_url="https://forgetrace.plant").get("/api/health")

    assert answer.headers["strict-transport-security"].startswith("max-age=")
