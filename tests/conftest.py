"""Shared fixtures: a fresh PostgreSQL database per test, on the server `make test` starts.

``FORGETRACE_TEST_PG_URL`` names the server's admin database (``scripts/postgres-test-server.sh
start`` prints it). A test that needs PostgreSQL fails, never skips, when it is missing or the
server cannot be reached: a green run must mean both engines were tested.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterator

import pytest
import sqlalchemy as sa
from sqlalchemy.pool import NullPool

pytest_plugins = ["tests.support.databases", "tests.support.twin_runs"]

PG_URL_VARIABLE = "FORGETRACE_TEST_PG_URL"
_HOW_TO_START = (
    "start the test server with `url=$(scripts/postgres-test-server.sh start)` and run "
    f"`{PG_URL_VARIABLE}=$url .venv/bin/pytest` (or use `make test`)"
)


@pytest.fixture(scope="session")
def postgres_admin() -> Iterator[sa.Engine]:
    """An autocommit engine on the test server's admin database."""
    url = os.environ.get(PG_URL_VARIABLE)
    if not url:
        pytest.fail(f"{PG_URL_VARIABLE} is not set: {_HOW_TO_START}", pytrace=False)
    engine = sa.create_engine(
        url, poolclass=NullPool, isolation_level="AUTOCOMMIT", connect_args={"connect_timeout": 5}
    )
    try:
        with engine.connect() as connection:
            connection.execute(sa.text("SELECT 1"))
    except sa.exc.DBAPIError as exc:
        engine.dispose()
        pytest.fail(
            f"the PostgreSQL test server at {PG_URL_VARIABLE}={url} is unreachable "
            f"({str(exc.orig).strip().splitlines()[0]}): {_HOW_TO_START}",
            pytrace=False,
        )
    yield engine
    engine.dispose()


@pytest.fixture
def postgres_url(postgres_admin: sa.Engine) -> Iterator[str]:
    """The URL of a new, empty database of its own; dropped after the test."""
    name = f"t_{secrets.token_hex(6)}"
    with postgres_admin.connect() as connection:
        connection.execute(sa.text(f'CREATE DATABASE "{name}"'))
    try:
        yield postgres_admin.url.set(database=name).render_as_string(hide_password=False)
    finally:
        with postgres_admin.connect() as connection:
            connection.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
