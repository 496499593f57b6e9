"""Usernames, passwords, roles, session policies and CSRF tokens (no database, no app)."""

from __future__ import annotations

import re

import pytest
from pydantic import ValidationError

from backend.api.csrf import CSRF_HEADER, csrf_problem, csrf_token
from backend.settings import load_settings
from backend.store.schema import ROLE_NAMES
from backend.store.users import (
    ROLES,
    SessionPolicy,
    check_password,
    check_role,
    check_username,
    new_password,
    new_session_secret,
    role_rank,
)


def test_roles_run_from_least_to_most_trusted_as_the_table_constrains_them() -> None:
    assert ROLES == ROLE_NAMES == ("viewer", "operator", "manager", "admin")
    assert [role_rank(role) for role in ROLES] == [0, 1, 2, 3]
    assert check_role("manager") == "manager"
    with pytest.raises(ValueError, match="unknown role 'root'"):
        check_role("root")


@pytest.mark.parametrize(
    ("given", "stored"),
    [("anna", "anna"), ("Anna.Kowalska", "anna.kowalska"), ("shift-2_lead", "shift-2_lead")],
)
def test_usernames_are_compared_without_case(given: str, stored: str) -> None:
    assert check_username(given) == stored


@pytest.mark.parametrize("name", ["", "two words", "-anna", "a" * 65, "anna;drop", "żaneta"])
def test_usernames_that_would_not_survive_a_shell_or_a_log_are_refused(name: str) -> None:
    with pytest.raises(ValueError, match="username"):
        check_username(name)


def test_a_password_needs_twelve_characters_and_at_most_1024() -> None:
    assert check_password("x" * 12) == "x" * 12
    with pytest.raises(ValueError, match="at least 12"):
        check_password("x" * 11)
    with pytest.raises(ValueError, match="at most 1024"):
        check_password("x" * 1025)


def test_generated_passwords_are_long_random_and_pass_the_check() -> None:
    passwords = {new_password() for _ in range(200)}

    assert len(passwords) == 200
    for password in passwords:
        assert re.fullmatch(r"[A-Za-z0-9_\-]{24}", password)
        check_password(password)


def test_session_secrets_have_256_random_bits() -> None:
    secrets = {new_session_secret() for _ in range(200)}
    assert len(secrets) == 200
    assert all(len(secret) == 43 for secret in secrets)


def test_the_default_policy_is_thirty_minutes_idle_and_twelve_hours_at_most() -> None:
    policy = SessionPolicy()
    assert (policy.idle_timeout_s, policy.absolute_timeout_s) == (1800, 43_200)
    assert policy.touch_interval_s == 60
    assert SessionPolicy(idle_timeout_s=120).touch_interval_s == 12


@pytest.mark.parametrize(
    "policy",
    [
        {"idle_timeout_s": 0},
        {"idle_timeout_s": 7200, "absolute_timeout_s": 3600},
        {"idle_timeout_s": 60, "touch_every_s": 60},
    ],
)
def test_policies_that_contradict_themselves_are_refused(policy: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="idle_timeout_s"):
        SessionPolicy(**policy)


def test_the_csrf_token_belongs_to_one_session_and_does_not_reveal_it() -> None:
    secret, other = new_session_secret(), new_session_secret()

    token = csrf_token(secret)

    assert token == csrf_token(secret)
    assert token != csrf_token(other)
    assert secret not in token


@pytest.mark.parametrize("method", ["GET", "HEAD", "OPTIONS"])
def test_reading_needs_no_csrf_token(method: str) -> None:
    assert csrf_problem(method, None, new_session_secret()) is None


@pytest.mark.parametrize("method", ["POST", "PUT", "PATCH", "DELETE"])
def test_a_change_needs_the_sessions_own_csrf_token(method: str) -> None:
    secret = new_session_secret()

    missing = csrf_problem(method, None, secret)
    wrong = csrf_problem(method, csrf_token(new_session_secret()), secret)

    assert missing is not None
    assert CSRF_HEADER in missing
    assert "missing" in missing
    assert wrong is not None
    assert "does not match" in wrong
    assert csrf_problem(method, csrf_token(secret), secret) is None


def test_the_settings_refuse_an_idle_timeout_longer_than_the_absolute_one() -> None:
    settings = load_settings(session_idle_timeout_s=900, session_absolute_timeout_s=8 * 3600)
    assert (settings.session_idle_timeout_s, settings.session_absolute_timeout_s) == (900, 28_800)

    with pytest.raises(ValidationError, match="must not exceed session_absolute_timeout_s"):
        load_settings(session_idle_timeout_s=86_400)
