"""Following the log live: ``wait_for`` wakes on commits here and in other processes.

Waiters that must be woken by a notification run on stores whose poll interval is an hour, so
that a passing test cannot be the polling safety net at work. SQLite has no notifications:
another process's append reaches its waiters by polling (every 50 ms here).
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import pytest
import sqlalchemy as sa

from backend.store import EventStore, StoreClosed, StoredFact, open_store
from backend.store.migrate import upgrade
from tests.integration.store.builders import registered, workpieces
from tests.integration.store.test_concurrency import DEADLINE_S, ROOT, wait_until

AN_HOUR_S = 3600.0
WOKEN_WITHIN_S = 15.0
"""Far below the waiters' own timeouts: a waiter still blocked by then was not woken."""


@pytest.fixture
def quiet_store(store_url: str) -> Iterator[EventStore]:
    """A store whose waiters never poll: only a commit notification can wake them."""
    opened = open_store(store_url, poll_interval_s=AN_HOUR_S)
    yield opened
    opened.close()


class Waiter:
    """``store.wait_for(after, DEADLINE_S)`` in a thread of its own."""

    def __init__(self, store: EventStore, after: int) -> None:
        self.head: int | None = None
        self.error: BaseException | None = None
        self._store = store
        self._thread = threading.Thread(target=self._run, args=(after,))
        self._thread.start()
        wait_until(lambda: store.waiters >= 1)

    def _run(self, after: int) -> None:
        try:
            self.head = self._store.wait_for(after, timeout_s=DEADLINE_S)
        except BaseException as exc:
            self.error = exc

    def woken(self) -> bool:
        self._thread.join(timeout=WOKEN_WITHIN_S)
        return not self._thread.is_alive()


def test_wait_for_returns_at_once_when_the_head_is_already_beyond(store: EventStore) -> None:
    store.append(workpieces(2))
    started = time.monotonic()

    assert store.wait_for(after=1, timeout_s=DEADLINE_S) == 2
    assert time.monotonic() - started < WOKEN_WITHIN_S


def test_wait_for_gives_the_current_head_when_nothing_commits_in_time(store: EventStore) -> None:
    store.append(workpieces(1))
    started = time.monotonic()

    assert store.wait_for(after=1, timeout_s=0.2) == 1
    assert time.monotonic() - started >= 0.2


def test_an_append_in_this_process_wakes_a_waiter(quiet_store: EventStore) -> None:
    waiter = Waiter(quiet_store, after=0)

    quiet_store.append(workpieces(3))

    assert waiter.woken()
    assert waiter.head == 3


def test_an_append_by_another_process_wakes_a_waiter(store_url: str, engine_name: str) -> None:
    # PostgreSQL: LISTEN/NOTIFY alone (waiters never poll). SQLite: polling the head.
    poll_s = AN_HOUR_S if engine_name == "postgres" else 0.05
    environment = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *sys.path])}
    with open_store(store_url, poll_interval_s=poll_s) as store:
        writer = subprocess.Popen(
            [sys.executable, "-m", "tests.integration.store.appender", store_url, "WP1"],
            cwd=ROOT,
            env=environment,
            text=True,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        try:
            assert writer.stdout is not None
            assert writer.stdin is not None
            assert writer.stdout.readline().strip() == "ready", writer.communicate()[1]
            waiter = Waiter(store, after=0)
            writer.stdin.write("go\n")
            writer.stdin.flush()

            assert waiter.woken()
            assert waiter.head == 1
            _, err = writer.communicate(timeout=DEADLINE_S)
            assert writer.returncode == 0, err
        finally:
            if writer.poll() is None:
                writer.kill()
                writer.wait()


def test_a_stop_request_ends_a_wait_early(quiet_store: EventStore) -> None:
    stop = threading.Event()
    heads: list[int] = []
    thread = threading.Thread(
        target=lambda: heads.append(quiet_store.wait_for(0, DEADLINE_S, stop))
    )
    thread.start()
    wait_until(lambda: quiet_store.waiters == 1)

    stop.set()
    quiet_store.wake_waiters()

    thread.join(timeout=WOKEN_WITHIN_S)
    assert heads == [0]


def test_closing_the_store_ends_waits_with_store_closed(quiet_store: EventStore) -> None:
    waiter = Waiter(quiet_store, after=0)

    quiet_store.close()

    assert waiter.woken()
    assert isinstance(waiter.error, StoreClosed)
    with pytest.raises(StoreClosed):
        quiet_store.head()


class TestSubscriptions:
    def test_a_subscription_yields_the_backlog_then_facts_as_they_commit(
        self, quiet_store: EventStore
    ) -> None:
        quiet_store.append(workpieces(3))
        received: list[StoredFact] = []
        subscription = quiet_store.subscribe(after=1, chunk=2)
        follower = threading.Thread(target=lambda: received.extend(subscription))
        follower.start()

        wait_until(lambda: len(received) == 2)
        quiet_store.append([registered("late-1", 10), registered("late-2", 11)])
        wait_until(lambda: len(received) == 4)
        subscription.stop()

        follower.join(timeout=WOKEN_WITHIN_S)
        assert not follower.is_alive()
        assert [e.position for e in received] == [2, 3, 4, 5]
        assert subscription.position == 5

    def test_closing_the_store_ends_its_subscriptions(self, quiet_store: EventStore) -> None:
        subscription = quiet_store.subscribe()
        follower = threading.Thread(target=lambda: list(subscription))
        follower.start()
        wait_until(lambda: quiet_store.waiters == 1)

        quiet_store.close()

        follower.join(timeout=WOKEN_WITHIN_S)
        assert not follower.is_alive()


def test_a_listener_whose_connection_is_killed_reconnects(postgres_url: str) -> None:
    upgrade(postgres_url)
    with (
        open_store(postgres_url, poll_interval_s=AN_HOUR_S) as follower,
        open_store(postgres_url) as writer,
    ):
        follower.wait_for(0, timeout_s=0)  # starts listening
        waiter = Waiter(follower, after=0)
        killed = terminate_listeners(postgres_url)
        assert killed >= 1

        writer.append(workpieces(1))

        assert waiter.woken()
        assert waiter.head == 1


def terminate_listeners(url: str) -> int:
    """Kill every connection of the database that is LISTENing (a network cut, a failover)."""
    engine = sa.create_engine(url)
    try:
        with engine.connect() as connection:
            return len(
                connection.execute(
                    sa.text(
                        "SELECT pg_terminate_backend(pid) FROM pg_stat_activity "
                        "WHERE datname = current_database() AND query LIKE 'LISTEN%'"
                    )
                ).all()
            )
    finally:
        engine.dispose()
