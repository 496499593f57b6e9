"""Users and their sessions in the store's database (backend/store/users.py), on both engines.

What the API relies on: only hashes are stored (argon2id for passwords, SHA-256 for session
secrets); a wrong password, an unknown name and a disabled account look alike; a session lasts
until the inactivity or the absolute timeout, a logout or the user being disabled, whichever
comes first, on the registry's clock.
"""

from __future__ import annotations

from collections.abc import Iterator
from datetime import timedelta

import pytest
import sqlalchemy as sa
from pwdlib import PasswordHash
from pwdlib.hashers.argon2 import Argon2Hasher

from backend.demo.accounts import demo_accounts
from backend.store.factory import create_engine_for
from backend.store.schema import ROLE_NAMES
from backend.store.users import (
    SessionPolicy,
    UnknownUser,
    UserNameTaken,
    UserRegistry,
    hash_session_secret,
    open_user_registry,
)
from tests.integration.store.conftest import SteppingClock
from tests.support.accounts import FAST_ARGON2, PASSWORD

POLICY = SessionPolicy(idle_timeout_s=30 * 60, absolute_timeout_s=12 * 3600, touch_every_s=60)


@pytest.fixture
def registry(store_url: str, clock: SteppingClock) -> Iterator[UserRegistry]:
    with open_user_registry(store_url, clock=clock, policy=POLICY, hasher=FAST_ARGON2) as opened:
        yield opened


def rows(url: str, table: str) -> list[dict[str, object]]:
    engine = create_engine_for(url)
    try:
        with engine.connect() as connection:
            found = connection.execute(sa.text(f"SELECT * FROM {table}")).mappings().all()
            return [dict(row) for row in found]
    finally:
        engine.dispose()


# -- accounts ---------------------------------------------------------------------------------


def test_a_user_is_stored_with_an_argon2id_hash_never_the_password(
    registry: UserRegistry, store_url: str, clock: SteppingClock
) -> None:
    added = registry.add("Anna", "operator", PASSWORD)

    assert (added.username, added.role, added.created, added.active) == (
        "anna",
        "operator",
        clock.now,
        True,
    )
    (row,) = rows(store_url, "users")
    assert str(row["password_hash"]).startswith("$argon2id$")
    assert all(PASSWORD not in str(value) for value in row.values())
    assert registry.users() == [added]
    assert registry.get("ANNA") == added


def test_a_name_is_never_reused_not_even_after_the_account_is_disabled(
    registry: UserRegistry,
) -> None:
    registry.add("anna", "viewer", PASSWORD)
    registry.disable("anna")

    with pytest.raises(UserNameTaken, match="'anna'"):
        registry.add("Anna", "admin", PASSWORD)


@pytest.mark.parametrize(
    ("username", "role", "password", "message"),
    [
        ("two words", "viewer", PASSWORD, "username"),
        ("anna", "superuser", PASSWORD, "unknown role"),
        ("anna", "viewer", "short", "at least 12"),
    ],
)
def test_malformed_accounts_are_refused_before_anything_is_stored(
    registry: UserRegistry, username: str, role: str, password: str, message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        registry.add(username, role, password)
    assert registry.users() == []


def test_only_the_right_password_of_an_active_account_authenticates(
    registry: UserRegistry,
) -> None:
    registry.add("anna", "manager", PASSWORD)
    registry.add("piotr", "viewer", PASSWORD)
    registry.disable("piotr")

    signed = registry.authenticate("Anna", PASSWORD)
    assert signed is not None
    assert (signed.username, signed.role) == ("anna", "manager")
    assert registry.authenticate("anna", PASSWORD + "!") is None
    assert registry.authenticate("nobody", PASSWORD) is None
    assert registry.authenticate("piotr", PASSWORD) is None


def test_a_hash_made_with_weaker_parameters_is_replaced_at_the_next_login(
    store_url: str, clock: SteppingClock
) -> None:
    weaker = PasswordHash((Argon2Hasher(time_cost=1, memory_cost=512, parallelism=1),))
    with open_user_registry(store_url, clock=clock, hasher=weaker) as old:
        old.add("anna", "viewer", PASSWORD)
    (before,) = rows(store_url, "users")

    with open_user_registry(store_url, clock=clock, hasher=FAST_ARGON2) as current:
        assert current.authenticate("anna", PASSWORD) is not None
        (after,) = rows(store_url, "users")
        assert after["password_hash"] != before["password_hash"]
        assert "m=1024" in str(after["password_hash"])
        assert current.authenticate("anna", PASSWORD) is not None


# -- sessions ---------------------------------------------------------------------------------


def test_a_session_is_stored_by_the_hash_of_its_secret(
    registry: UserRegistry, store_url: str, clock: SteppingClock
) -> None:
    user = registry.add("anna", "viewer", PASSWORD)

    issued = registry.start_session(user)

    (row,) = rows(store_url, "user_sessions")
    assert row["session_sha256"] == hash_session_secret(issued.secret)
    assert all(issued.secret not in str(value) for value in row.values())
    found = registry.session(issued.secret)
    assert found is not None
    assert found.user == user
    assert found.expires - clock.now == timedelta(seconds=POLICY.absolute_timeout_s)
    assert registry.session(issued.secret + "x") is None


def test_a_session_unused_for_the_inactivity_timeout_ends(
    registry: UserRegistry, clock: SteppingClock
) -> None:
    secret = registry.start_session(registry.add("anna", "viewer", PASSWORD)).secret

    clock.advance(POLICY.idle_timeout_s - 1)
    assert registry.session(secret) is not None  # activity: the idle clock starts again
    clock.advance(POLICY.idle_timeout_s - 1)
    assert registry.session(secret) is not None
    clock.advance(POLICY.idle_timeout_s)
    assert registry.session(secret) is None


def test_a_busy_session_still_ends_at_the_absolute_timeout(
    registry: UserRegistry, clock: SteppingClock
) -> None:
    secret = registry.start_session(registry.add("anna", "viewer", PASSWORD)).secret
    step_s = POLICY.idle_timeout_s / 2

    elapsed_s = 0.0
    while elapsed_s + step_s < POLICY.absolute_timeout_s:
        clock.advance(step_s)
        elapsed_s += step_s
        assert registry.session(secret) is not None, f"ended after {elapsed_s} s"
    clock.advance(POLICY.absolute_timeout_s - elapsed_s)
    assert registry.session(secret) is None


def test_last_seen_is_written_at_most_once_per_touch_interval(
    registry: UserRegistry, store_url: str, clock: SteppingClock
) -> None:
    secret = registry.start_session(registry.add("anna", "viewer", PASSWORD)).secret
    started_ms = int(str(rows(store_url, "user_sessions")[0]["last_seen_ms"]))

    clock.advance(30)
    registry.session(secret)
    assert rows(store_url, "user_sessions")[0]["last_seen_ms"] == started_ms
    clock.advance(30)
    registry.session(secret)
    assert rows(store_url, "user_sessions")[0]["last_seen_ms"] == started_ms + 60_000


def test_a_logout_ends_the_session_and_only_that_one(registry: UserRegistry) -> None:
    user = registry.add("anna", "viewer", PASSWORD)
    office, floor = registry.start_session(user), registry.start_session(user)

    assert registry.end_session(office.secret) is True

    assert registry.session(office.secret) is None
    assert registry.session(floor.secret) is not None
    assert registry.end_session(office.secret) is False  # nothing left to end


def test_disabling_a_user_ends_all_their_sessions_and_refuses_new_ones(
    registry: UserRegistry, store_url: str
) -> None:
    anna = registry.add("anna", "operator", PASSWORD)
    piotr = registry.add("piotr", "operator", PASSWORD)
    hers = [registry.start_session(anna).secret for _ in range(2)]
    his = registry.start_session(piotr).secret

    disabled = registry.disable("anna")

    assert (disabled.sessions_ended, disabled.already, disabled.user.active) == (2, False, False)
    assert [registry.session(secret) for secret in hers] == [None, None]
    assert registry.session(his) is not None
    with pytest.raises(UnknownUser):
        registry.start_session(anna)
    assert {row["ended_why"] for row in rows(store_url, "user_sessions")} == {"disabled", None}
    again = registry.disable("anna")
    assert (again.sessions_ended, again.already) == (0, True)


def test_disabling_an_unknown_user_names_them(registry: UserRegistry) -> None:
    with pytest.raises(UnknownUser, match="'nobody'"):
        registry.disable("nobody")


def test_the_demo_has_one_user_per_role_each_signing_in_with_its_printed_password(
    registry: UserRegistry,
) -> None:
    passwords = demo_accounts(registry)
    assert sorted(passwords) == sorted(ROLE_NAMES)
    assert len(set(passwords.values())) == len(ROLE_NAMES)
    for name, password in passwords.items():
        user = registry.authenticate(name, password)
        assert user is not None
        assert user.role == name
        assert registry.authenticate(name, password + "x") is None
