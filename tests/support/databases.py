"""Fixtures for tests that run on both engines: a migrated database of the test's own, and its
event store. Registered for the whole suite by ``tests/conftest.py`` (``pytest_plugins``); a
module that needs something else defines its own fixture of the same name.

``engine_name`` is parametrised over SQLite and PostgreSQL (the latter marked ``postgres``, on
the server ``make test`` starts); ``sqlite_only`` pins a test to SQLite, for what the API
decides before the store is asked (validation, roles, tokens): one engine is enough there.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from backend.store import open_store
from backend.store.base import EventStore
from backend.store.migrate import upgrade

sqlite_only = pytest.mark.parametrize("engine_name", ["sqlite"])


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def engine_name(request: pytest.FixtureRequest) -> str:
    name: str = request.param
    return name


@pytest.fixture
def empty_url(engine_name: str, request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """A database of this test's own, with no schema yet."""
    if engine_name == "postgres":
        url: str = request.getfixturevalue("postgres_url")
        return url
    return f"sqlite:///{tmp_path}/forgetrace.db"


@pytest.fixture
def database_url(empty_url: str) -> str:
    """A migrated database of this test's own."""
    upgrade(empty_url)
    return empty_url


@pytest.fixture
def store(database_url: str) -> Iterator[EventStore]:
    with open_store(database_url) as opened:
        yield opened
