"""Login rate limiting that slows a password guesser without locking the real user out.

Failures are counted per (username, client address) pair. After ``LoginLimits.free_failures``
failed attempts the pair must wait before its next attempt: ``first_delay_s``, doubling with
every further failure, at most ``max_delay_s`` (exponential backoff, as OWASP's authentication
cheat sheet suggests instead of a hard lockout). An attempt during the wait is answered 429
with ``Retry-After`` and its password is not checked. A successful login clears the pair.

Because the key includes the address, an attacker guessing ``anna``'s password from elsewhere
only slows themselves: Anna, from her own terminal, signs in as usual. The limit is the same
whether or not the username exists, so a 429 tells nothing about which accounts exist.

What this does not do: slow one address spraying many usernames (each pair has its own free
failures), or separate users behind one address (a proxy, NAT); behind a reverse proxy, run
uvicorn with ``--proxy-headers`` and ``--forwarded-allow-ips`` so the address is the client's.
Counts live in this process's memory: with several API processes each keeps its own, and a
restart forgets them (bounded at ``max_pairs``, the least recently failed forgotten first).
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

Pair = tuple[str, str]


@dataclass(frozen=True, slots=True)
class LoginLimits:
    free_failures: int = 5
    first_delay_s: float = 30.0
    max_delay_s: float = 15 * 60.0
    forget_after_s: float = 24 * 60 * 60.0
    """A pair without a failure for this long starts afresh."""
    max_pairs: int = 10_000

    def __post_init__(self) -> None:
        if self.free_failures < 1:
            raise ValueError("free_failures must be at least 1")
        if not 0 < self.first_delay_s <= self.max_delay_s <= self.forget_after_s:
            raise ValueError("need 0 < first_delay_s <= max_delay_s <= forget_after_s")
        if self.max_pairs < 1:
            raise ValueError("max_pairs must be at least 1")

    def delay_s(self, failures: int) -> float:
        """How long a pair waits after its ``failures``-th consecutive failure."""
        if failures < self.free_failures:
            return 0.0
        doublings = min(failures - self.free_failures, 32)  # 2**32 is past any cap
        return min(self.max_delay_s, self.first_delay_s * 2.0**doublings)


@dataclass(slots=True)
class _Record:
    failures: int
    last_failure_s: float
    blocked_until_s: float


class LoginLimiter:
    """Counts failed logins per (username, address) and says how long a pair must wait.

    ``clock`` is a monotonic clock in seconds (tests pass their own and step it).
    """

    def __init__(
        self, limits: LoginLimits | None = None, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.limits = limits or LoginLimits()
        self._clock = clock
        self._records: OrderedDict[Pair, _Record] = OrderedDict()
        self._lock = threading.Lock()

    def retry_after_s(self, username: str, address: str) -> float:
        """Seconds until this pair may try again; 0 if it may now."""
        now = self._clock()
        with self._lock:
            record = self._current((username, address), now)
            return 0.0 if record is None else max(0.0, record.blocked_until_s - now)

    def failed(self, username: str, address: str) -> float:
        """Count a failed attempt; the wait it imposes on the pair's next attempt (0: none)."""
        now = self._clock()
        pair = (username, address)
        with self._lock:
            record = self._current(pair, now)
            failures = 1 if record is None else record.failures + 1
            delay = self.limits.delay_s(failures)
            self._records[pair] = _Record(failures, now, now + delay)
            self._records.move_to_end(pair)
            while len(self._records) > self.limits.max_pairs:
                self._records.popitem(last=False)
            return delay

    def succeeded(self, username: str, address: str) -> None:
        """The pair signed in: its failures are forgiven."""
        with self._lock:
            self._records.pop((username, address), None)

    def _current(self, pair: Pair, now: float) -> _Record | None:
        record = self._records.get(pair)
        if record is not None and now - record.last_failure_s >= self.limits.forget_after_s:
            del self._records[pair]
            return None
        return record
