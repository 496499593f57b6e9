"""The API against its own OpenAPI description, by Schemathesis (issue 6's checks).

Every operation is called with data generated from the schema, valid and invalid, and every
check Schemathesis has is applied: no server error, every answer's status code, headers and
body as described, invalid input refused, a secured operation refused without its credentials
(``ignored_auth``), ``Allow`` on 405 naming the path's methods. Calls are authenticated as
the schema's security schemes say: a signed-in admin's session cookie with its CSRF token, or
an ingest token for the worker routes. Each call signs in afresh, so a generated
``DELETE /api/session`` ends only its own session.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings
from schemathesis.config import SchemathesisConfig

from backend.api.app import create_app
from backend.sites import default_site
from backend.store import open_store
from backend.store.migrate import upgrade
from backend.store.tokens import open_token_registry
from backend.store.users import open_user_registry
from tests.support.accounts import FAST_ARGON2, PASSWORD, sign_in

EXAMPLES = int(os.environ.get("FORGETRACE_SCHEMA_EXAMPLES", "25"))
"""Per operation and phase: 25 (about a minute) in the suite; set the variable higher for a
deeper search by hand."""


class Credentials:
    """A fresh admin session (cookie and CSRF header) per call, and the ingest token."""

    def __init__(self, client: TestClient, ingest_token: str, raw: dict[str, Any]) -> None:
        self.client, self.ingest_token, self.raw = client, ingest_token, raw

    def schemes(self, case: Any) -> set[str]:
        operation = self.raw["paths"][case.operation.path][case.operation.method.lower()]
        return {name for rule in operation.get("security", []) for name in rule}

    def session(self) -> tuple[str, dict[str, str]]:
        self.client.cookies.clear()
        headers = sign_in(self.client, "admin")
        return self.client.cookies["forgetrace_session"], headers


class ApiUnderTest:
    """The app on a fresh SQLite store in a folder of its own, with an admin and a worker.

    Built when the module is collected: Schemathesis makes one test per operation from the
    loaded schema (its fixture-based loader does not work with this pytest)."""

    def __init__(self) -> None:
        self.folder = tempfile.TemporaryDirectory(prefix="forgetrace-schema-")
        url = f"sqlite:///{Path(self.folder.name) / 'events.db'}"
        upgrade(url)
        self._open = contextlib.ExitStack()
        store = self._open.enter_context(open_store(url))
        tokens = self._open.enter_context(open_token_registry(url))
        users = self._open.enter_context(open_user_registry(url, hasher=FAST_ARGON2))
        users.add("admin", "admin", PASSWORD)
        self.ingest_token = tokens.create("worker", ["ingest"]).secret
        self.app = create_app(store, default_site(), tokens=tokens, users=users)
        self.app.state.live.max_stream_s = 0.0  # the live stream answers what it has, then ends

    def close(self) -> None:
        self._open.close()
        self.folder.cleanup()


REFUSALS = ["400", "401", "403", "404", "405", "406", "409", "415", "422", "428", "429"]
CONFIG = SchemathesisConfig.from_dict(
    {
        "checks": {
            # 413: an ingest batch over its maxItems is too large, not malformed
            "negative_data_rejection": {"expected-statuses": [*REFUSALS, "413"]},
        },
        "operations": [
            {
                # A place must lie on the site's floorplan, a camera must be one of the site's,
                # a recovery gives both x and y or neither, an opaque cursor must be one this
                # API issued, a frame or keyframe must be a JPEG, not any bytes: limits of the
                # site, between fields, of the server and of a format, which the schema does not
                # state. 422 names the field.
                "include-path-regex": (
                    "^/api/(commands/|ingest/facts$|ingest/cameras|ingest/evidence$|events$)"
                ),
                "checks": {
                    "positive_data_acceptance": {
                        "expected-statuses": ["2xx", "401", "403", "404", "409", "422"]
                    }
                },
            },
            {
                # A window is at most 92 days long (backend.api.analytics): a limit between two
                # parameters, which a schema cannot state. 422 names it.
                "include-path-regex": "^/api/(analytics|exports)/",
                "checks": {
                    "positive_data_acceptance": {
                        "expected-statuses": ["2xx", "401", "403", "404", "409", "422"]
                    }
                },
            },
        ],
    }
)
API = ApiUnderTest()
schema = schemathesis.openapi.from_asgi("/openapi.json", API.app, config=CONFIG)
credentials = Credentials(TestClient(API.app), API.ingest_token, schema.raw_schema)


@schema.auth(refresh_interval=None)
class Auth:
    def get(self, case: Any, context: Any) -> dict[str, Any]:
        schemes = credentials.schemes(case)
        if "ApiToken" in schemes and "Session" not in schemes:
            return {"headers": {"Authorization": f"Bearer {credentials.ingest_token}"}}
        cookie, headers = credentials.session()
        return {"headers": headers, "cookies": {"forgetrace_session": cookie}}

    def set(self, case: Any, data: dict[str, Any], context: Any) -> None:
        case.headers = {**(case.headers or {}), **data["headers"]}
        case.cookies = {**(case.cookies or {}), **data.get("cookies", {})}


@pytest.fixture(scope="module", autouse=True)
def closed_at_the_end() -> Iterator[None]:
    yield
    API.close()


@schema.parametrize()
@settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
def test_the_api_keeps_to_its_openapi_description(case: Any) -> None:
    case.call_and_validate()
