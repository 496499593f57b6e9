"""Following the log live: waking readers when the head moves, and subscriptions built on it.

``HeadWatch`` is the in-process half: a ``threading.Condition`` that appends notify after they
commit, with a generation counter so that a wake-up between a reader's look at the head and its
wait is never lost. The other half is per engine: PostgreSQL's LISTEN/NOTIFY listener bumps the
same generation when another process commits; SQLite has no such channel, so waiters re-read
the head every ``poll_interval_s`` (that interval also bounds how long a missed notification,
e.g. during a reconnect, can delay a PostgreSQL waiter).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

from backend.store.errors import StoreClosed

if TYPE_CHECKING:
    from backend.store.base import EventStore, StoredFact


class HeadWatch:
    """Blocks readers until the head moves, a stop is requested, or time runs out."""

    def __init__(self, poll_interval_s: float) -> None:
        if poll_interval_s <= 0:
            raise ValueError("poll_interval_s must be positive")
        self.poll_interval_s = poll_interval_s
        self._condition = threading.Condition()
        self._generation = 0
        self._waiters = 0
        self._closed = False

    @property
    def waiters(self) -> int:
        with self._condition:
            return self._waiters

    @property
    def closed(self) -> bool:
        return self._closed

    def notify(self) -> None:
        """Something may have changed (a commit here, a notification from elsewhere)."""
        with self._condition:
            self._generation += 1
            self._condition.notify_all()

    def close(self) -> None:
        with self._condition:
            self._closed = True
            self._generation += 1
            self._condition.notify_all()

    def wait(
        self,
        after: int,
        timeout_s: float,
        read_head: Callable[[], int],
        stop: threading.Event | None = None,
    ) -> int:
        deadline = time.monotonic() + max(0.0, timeout_s)
        while True:
            with self._condition:
                if self._closed:
                    raise StoreClosed("the event store was closed")
                generation = self._generation
            # Read the head outside the lock; a commit after this read bumps the generation,
            # so the check below either sees it or is already waiting when it is notified.
            head = read_head()
            remaining = deadline - time.monotonic()
            if head > after or remaining <= 0 or (stop is not None and stop.is_set()):
                return head
            with self._condition:
                if self._generation == generation and not self._closed:
                    self._waiters += 1
                    try:
                        self._condition.wait(min(remaining, self.poll_interval_s))
                    finally:
                        self._waiters -= 1


class Subscription:
    """Iterates every fact after a position as it commits, until ``stop()`` or the store closes.

    Iterate it in one thread; call ``stop()`` from any thread (or from inside the loop). It
    is also a context manager that stops on exit.
    """

    def __init__(self, store: EventStore, after: int, chunk: int, idle_wait_s: float = 1.0):
        if chunk < 1:
            raise ValueError("chunk must be at least 1")
        self._store = store
        self._chunk = chunk
        self._idle_wait_s = idle_wait_s
        self._stopped = threading.Event()
        self.position = after
        """The position of the last fact handed out (where a restart would resume)."""

    def stop(self) -> None:
        self._stopped.set()
        self._store.wake_waiters()

    @property
    def stopped(self) -> bool:
        return self._stopped.is_set()

    def __iter__(self) -> Iterator[StoredFact]:
        while not self._stopped.is_set():
            try:
                entries = self._store.read_entries(self.position, self._chunk)
                if not entries:
                    self._store.wait_for(self.position, self._idle_wait_s, self._stopped)
                    continue
            except StoreClosed:
                return
            for entry in entries:
                if self._stopped.is_set():
                    return
                self.position = entry.position
                yield entry

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()
