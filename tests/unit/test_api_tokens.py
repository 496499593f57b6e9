"""API token secrets, their hashes, names and scopes (backend/store/tokens.py, no database)."""

from __future__ import annotations

import hashlib
import re
from datetime import UTC, datetime

import pytest

from backend.store.tokens import (
    SECRET_PREFIX,
    ApiToken,
    IssuedToken,
    check_name,
    hash_secret,
    new_secret,
    parse_scopes,
)

CREATED = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)


def test_a_secret_is_32_random_bytes_urlsafe_behind_a_recognisable_prefix() -> None:
    secret = new_secret()

    assert secret.startswith(SECRET_PREFIX)
    assert re.fullmatch(r"[A-Za-z0-9_\-]{43}", secret.removeprefix(SECRET_PREFIX))


def test_no_two_secrets_are_alike() -> None:
    assert len({new_secret() for _ in range(1_000)}) == 1_000


def test_the_stored_hash_is_the_sha256_of_the_secret_and_does_not_contain_it() -> None:
    secret = new_secret()

    digest = hash_secret(secret)

    assert digest == hashlib.sha256(secret.encode()).hexdigest()
    assert re.fullmatch(r"[0-9a-f]{64}", digest)
    assert secret not in digest
    assert hash_secret(secret) == digest
    assert hash_secret(secret + "x") != digest


@pytest.mark.parametrize(
    "name", ["w", "site-1-perception", "cam_3.ingest", "mes:feed", "A" * 64, "0worker"]
)
def test_names_a_plant_would_choose_are_accepted(name: str) -> None:
    assert check_name(name) == name


@pytest.mark.parametrize(
    "name", ["", "two words", "-leading-dash", "A" * 65, "naïve", "semi;colon", "slash/ed"]
)
def test_names_that_would_not_survive_a_shell_or_a_log_are_refused(name: str) -> None:
    with pytest.raises(ValueError, match="token name"):
        check_name(name)


@pytest.mark.parametrize(
    ("given", "scopes"),
    [
        (["ingest"], ("ingest",)),
        (["export", "ingest"], ("ingest", "export")),
        (["ingest", "ingest"], ("ingest",)),
    ],
)
def test_scopes_are_kept_once_each_in_a_fixed_order(
    given: list[str], scopes: tuple[str, ...]
) -> None:
    assert parse_scopes(given) == scopes


@pytest.mark.parametrize(("given", "message"), [([], "at least one"), (["admin"], "'admin'")])
def test_no_scope_or_an_unknown_one_is_refused(given: list[str], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_scopes(given)


def test_a_token_grants_only_its_scopes_and_nothing_once_revoked() -> None:
    live = ApiToken("w", ("ingest",), CREATED)
    revoked = ApiToken("w", ("ingest",), CREATED, revoked=CREATED)

    assert live.grants("ingest")
    assert not live.grants("export")
    assert not revoked.grants("ingest")
    assert not revoked.active


def test_an_issued_token_does_not_show_its_secret_when_printed() -> None:
    secret = new_secret()
    issued = IssuedToken(ApiToken("w", ("ingest",), CREATED), secret)

    assert secret not in repr(issued)
    assert secret not in str(issued)
