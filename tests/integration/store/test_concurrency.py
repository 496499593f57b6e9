"""Concurrent writers: optimistic concurrency, serialised appends, and no skipped positions.

The held-transaction test is the case Marten got wrong (NOTES.md, "Event stores"): a writer
holding an uncommitted position must neither be overtaken by a later writer nor be skipped by a
reader that catches up meanwhile.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import pytest

from backend.domain.timestamps import to_ms
from backend.store import AppendResult, ConcurrencyConflict, EventStore
from tests.integration.store.builders import registered, registered_workpieces, workpieces
from tests.integration.store.raw import RawDatabase

T = TypeVar("T")
ROOT = Path(__file__).resolve().parents[3]
DEADLINE_S = 60.0


def run_in_threads(count: int, work: Callable[[int], T]) -> list[T | Exception]:
    """Run ``work(i)`` in ``count`` threads released together; their results or exceptions."""
    barrier = threading.Barrier(count)
    outcomes: list[T | Exception] = [RuntimeError("did not run")] * count

    def run(index: int) -> None:
        barrier.wait(timeout=DEADLINE_S)
        try:
            outcomes[index] = work(index)
        except Exception as exc:
            outcomes[index] = exc

    threads = [threading.Thread(target=run, args=(i,)) for i in range(count)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=DEADLINE_S)
        assert not thread.is_alive(), "a writer thread did not finish"
    return outcomes


def test_an_append_expecting_the_head_succeeds(store: EventStore) -> None:
    store.append(workpieces(2))

    result = store.append([registered("WP9", 9)], expected_position=2)

    assert result.positions == (3,)


def test_an_append_expecting_another_head_conflicts_and_stores_nothing(store: EventStore) -> None:
    store.append(workpieces(2))

    with pytest.raises(ConcurrencyConflict) as raised:
        store.append([registered("WP9", 9)], expected_position=1)

    assert (raised.value.expected, raised.value.actual) == (1, 2)
    assert store.head() == 2


def test_an_empty_append_checks_the_expected_position_and_changes_nothing(
    store: EventStore,
) -> None:
    store.append(workpieces(1))

    assert store.append([], expected_position=1).head == 1
    with pytest.raises(ConcurrencyConflict):
        store.append([], expected_position=0)
    assert store.head() == 1


def test_racing_writers_in_threads_exactly_one_wins(store: EventStore) -> None:
    outcomes = run_in_threads(
        8, lambda i: store.append([registered(f"WP{i}")], expected_position=0)
    )

    winners = [o for o in outcomes if not isinstance(o, ConcurrencyConflict)]
    conflicts = [o for o in outcomes if isinstance(o, ConcurrencyConflict)]
    assert len(winners) == 1, outcomes
    assert [c.actual for c in conflicts] == [1] * 7
    assert len(store.read()) == 1


def test_racing_writers_in_processes_exactly_one_wins(store: EventStore, store_url: str) -> None:
    environment = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *sys.path])}
    writers = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "tests.integration.store.appender",
                store_url,
                f"WP{i}",
                "--expected",
                "0",
            ],
            cwd=ROOT,
            env=environment,
            text=True,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        for i in range(4)
    ]
    try:
        for writer in writers:
            assert writer.stdout is not None
            line = writer.stdout.readline().strip()
            assert line == "ready", writer.communicate(timeout=DEADLINE_S)[1]
        for writer in writers:
            assert writer.stdin is not None
            writer.stdin.write("go\n")
            writer.stdin.flush()
        replies = []
        for writer in writers:
            out, err = writer.communicate(timeout=DEADLINE_S)
            assert writer.returncode == 0, err
            replies.append(json.loads(out))
    finally:
        for writer in writers:
            if writer.poll() is None:
                writer.kill()
                writer.wait()

    assert sorted(replies, key=str) == [{"conflict": 1}] * 3 + [{"position": 1}]
    assert store.head() == 1


def test_writers_that_retry_on_conflict_all_get_in_once(store: EventStore) -> None:
    def append_with_retries(index: int) -> int:
        while True:
            head = store.head()
            try:
                return store.append([registered(f"WP{index}")], expected_position=head).head
            except ConcurrencyConflict:
                continue

    run_in_threads(6, append_with_retries)

    assert sorted(registered_workpieces(store.read())) == [f"WP{i}" for i in range(6)]


def test_concurrent_appends_get_gap_free_positions_without_duplicates(
    store: EventStore,
) -> None:
    def append_batches(writer: int) -> list[int]:
        positions: list[int] = []
        for batch in range(20):
            facts = [registered(f"W{writer}-{batch}-{i}", batch) for i in range(5)]
            positions.extend(store.append(facts).positions)
        return positions

    outcomes = run_in_threads(6, append_batches)

    per_writer = [o for o in outcomes if isinstance(o, list)]
    assert len(per_writer) == 6, outcomes
    assert sorted(p for positions in per_writer for p in positions) == list(range(1, 601))
    for positions in per_writer:
        assert positions == sorted(positions)
    assert len(set(registered_workpieces(store.read()))) == 600


def test_a_held_append_transaction_is_neither_overtaken_nor_skipped(
    store: EventStore, raw: RawDatabase
) -> None:
    store.append(workpieces(2))
    seen: list[int] = []
    subscription = store.subscribe(after=0)

    def follow() -> None:
        for entry in subscription:
            seen.append(entry.position)

    follower = threading.Thread(target=follow)
    follower.start()

    # Someone else's append: it holds the lock and has written position 3, not committed.
    holder = raw.connect()
    raw.begin_holding_append_lock(holder)
    raw.insert_event(holder, 3, registered("held", 3), to_ms(registered("held").time))

    # Readers see only committed facts.
    assert store.head() == 2
    assert [e.position for e in store.read_entries(after=0)] == [1, 2]

    # A second writer queues behind the held lock instead of taking position 4 first.
    second: list[AppendResult] = []
    with raw.watching_for_lock_waits() as writer_waits:
        writer = threading.Thread(target=lambda: second.append(store.append([registered("WP4")])))
        writer.start()
        assert writer_waits.wait(DEADLINE_S), "the second writer never asked for the lock"
        assert writer.is_alive()
        assert store.read_entries(after=2) == []

        holder.commit()

    writer.join(timeout=DEADLINE_S)
    assert [r.positions for r in second] == [(4,)]
    assert [e.position for e in store.read_entries(after=2)] == [3, 4]
    wait_until(lambda: len(seen) == 4)
    subscription.stop()
    follower.join(timeout=DEADLINE_S)
    assert seen == [1, 2, 3, 4]


def wait_until(condition: Callable[[], bool], timeout_s: float = DEADLINE_S) -> None:
    ready = threading.Event()
    deadline = threading.Timer(timeout_s, ready.set)
    deadline.start()
    try:
        while not condition():
            assert not ready.wait(0.01), "condition not met before the deadline"
    finally:
        deadline.cancel()
