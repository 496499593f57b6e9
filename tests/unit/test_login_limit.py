"""Login rate limiting (backend/api/login_limit.py): backoff per (username, address) pair."""

from __future__ import annotations

import pytest

from backend.api.login_limit import LoginLimiter, LoginLimits

LIMITS = LoginLimits(free_failures=5, first_delay_s=30, max_delay_s=900, forget_after_s=86_400)


class Seconds:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def clock() -> Seconds:
    return Seconds()


@pytest.fixture
def limiter(clock: Seconds) -> LoginLimiter:
    return LoginLimiter(LIMITS, clock=clock)


@pytest.mark.parametrize(
    ("failures", "delay_s"),
    [(0, 0), (1, 0), (4, 0), (5, 30), (6, 60), (7, 120), (9, 480), (10, 900), (60, 900)],
)
def test_the_wait_doubles_after_the_free_failures_up_to_the_cap(
    failures: int, delay_s: float
) -> None:
    assert LIMITS.delay_s(failures) == delay_s


def test_five_failures_make_the_pair_wait_and_the_wait_runs_out(
    limiter: LoginLimiter, clock: Seconds
) -> None:
    for _ in range(4):
        assert limiter.failed("anna", "10.0.0.66") == 0
        assert limiter.retry_after_s("anna", "10.0.0.66") == 0

    assert limiter.failed("anna", "10.0.0.66") == 30

    clock.now = 10
    assert limiter.retry_after_s("anna", "10.0.0.66") == 20
    clock.now = 30
    assert limiter.retry_after_s("anna", "10.0.0.66") == 0
    assert limiter.failed("anna", "10.0.0.66") == 60


def test_another_address_or_another_username_is_not_slowed(limiter: LoginLimiter) -> None:
    for _ in range(20):
        limiter.failed("anna", "10.0.0.66")

    assert limiter.retry_after_s("anna", "10.0.0.12") == 0
    assert limiter.retry_after_s("piotr", "10.0.0.66") == 0


def test_a_successful_login_forgives_the_failures(limiter: LoginLimiter, clock: Seconds) -> None:
    for _ in range(5):
        limiter.failed("anna", "10.0.0.12")
    clock.now = 30

    limiter.succeeded("anna", "10.0.0.12")

    assert [limiter.failed("anna", "10.0.0.12") for _ in range(5)] == [0, 0, 0, 0, 30]


def test_failures_are_forgotten_after_a_quiet_day(limiter: LoginLimiter, clock: Seconds) -> None:
    for _ in range(7):
        limiter.failed("anna", "10.0.0.12")

    clock.now = 86_400

    assert limiter.retry_after_s("anna", "10.0.0.12") == 0
    assert limiter.failed("anna", "10.0.0.12") == 0


def test_memory_is_bounded_forgetting_the_least_recent_failure_first(clock: Seconds) -> None:
    limiter = LoginLimiter(LoginLimits(free_failures=1, max_pairs=2), clock=clock)
    for username in ("a", "b", "c"):
        limiter.failed(username, "10.0.0.66")

    assert limiter.retry_after_s("a", "10.0.0.66") == 0
    assert limiter.retry_after_s("b", "10.0.0.66") > 0
    assert limiter.retry_after_s("c", "10.0.0.66") > 0


@pytest.mark.parametrize(
    ("limits", "message"),
    [
        ({"free_failures": 0}, "free_failures"),
        ({"first_delay_s": 0}, "first_delay_s"),
        ({"first_delay_s": 60, "max_delay_s": 30}, "max_delay_s"),
        ({"max_pairs": 0}, "max_pairs"),
    ],
)
def test_limits_that_would_not_limit_are_refused(limits: dict[str, float], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        LoginLimits(**limits)  # type: ignore[arg-type]
