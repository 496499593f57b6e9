"""Users, sessions and a clock for the API's tests: signing in as each role without waiting.

``FAST_ARGON2`` is still argon2id, with the smallest cost parameters: the production ones
(64 MiB, 3 passes) would spend most of a test run hashing. ``ShopClock`` is one clock for the
user registry (datetimes) and the login limiter (monotonic seconds), moved by hand, so a test
of a timeout steps over it instead of sleeping.
"""

from __future__ import annotations

import threading
from datetime import UTC, datetime, timedelta

from fastapi.testclient import TestClient
from pwdlib import PasswordHash
from pwdlib.hashers.argon2 import Argon2Hasher

from backend.api.csrf import CSRF_HEADER

FAST_ARGON2 = PasswordHash((Argon2Hasher(time_cost=1, memory_cost=1024, parallelism=1),))
START = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)
PASSWORD = "glowing billet 1250C"
"""Every test user's password (long enough for ``check_password``)."""


class ShopClock:
    """Stands still until ``advance`` moves it; callable for datetimes, ``monotonic`` for s."""

    def __init__(self, now: datetime = START) -> None:
        self.now = now
        self._lock = threading.Lock()

    def __call__(self) -> datetime:
        with self._lock:
            return self.now

    def monotonic(self) -> float:
        with self._lock:
            return (self.now - START).total_seconds()

    def advance(self, seconds: float) -> None:
        with self._lock:
            self.now += timedelta(seconds=seconds)


def sign_in(client: TestClient, username: str, password: str = PASSWORD) -> dict[str, str]:
    """Sign ``client`` in (its cookie jar keeps the session); the headers its writes need."""
    answer = client.post("/api/session", json={"username": username, "password": password})
    assert answer.status_code == 200, answer.text
    token: str = answer.json()["csrf_token"]
    return {CSRF_HEADER: token}
