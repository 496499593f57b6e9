"""The store fixture: every test of this folder runs on SQLite and on PostgreSQL.

Each test gets a database of its own, migrated with ``backend.store.migrate.upgrade``: a file
under ``tmp_path``, or a fresh PostgreSQL database (``postgres_url`` in tests/conftest.py).
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from datetime import datetime, timedelta
from pathlib import Path

import pytest

from backend.store import EventStore, open_store
from backend.store.migrate import upgrade
from tests.integration.store.builders import START
from tests.integration.store.raw import RawDatabase, raw_database


class SteppingClock:
    """The store's clock in tests: stands still until moved."""

    def __init__(self, now: datetime) -> None:
        self.now = now
        self.calls = 0
        self._lock = threading.Lock()

    def __call__(self) -> datetime:
        with self._lock:
            self.calls += 1
            return self.now

    def advance(self, seconds: float) -> None:
        with self._lock:
            self.now += timedelta(seconds=seconds)


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def engine_name(request: pytest.FixtureRequest) -> str:
    name: str = request.param
    return name


@pytest.fixture
def empty_url(engine_name: str, request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """A database of this test's own, without the schema."""
    if engine_name == "sqlite":
        return f"sqlite:///{tmp_path}/events.db"
    url: str = request.getfixturevalue("postgres_url")
    return url


@pytest.fixture
def store_url(empty_url: str) -> str:
    upgrade(empty_url)
    return empty_url


@pytest.fixture
def clock() -> SteppingClock:
    return SteppingClock(START + timedelta(hours=1))


@pytest.fixture
def store(store_url: str, clock: SteppingClock) -> Iterator[EventStore]:
    opened = open_store(store_url, clock=clock)
    yield opened
    opened.close()


@pytest.fixture
def raw(store_url: str) -> Iterator[RawDatabase]:
    database = raw_database(store_url)
    yield database
    database.close()
