"""``forgetrace users token create|list|revoke`` (backend/cli/users.py) on a real database.

The secret is printed once, on standard output alone, and never again: the database keeps its
SHA-256, ``list`` shows names, scopes and dates only, and ``revoke`` stops the secret working at
the ingest API from the next request on.
"""

from __future__ import annotations

import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient

from backend.api.app import create_app
from backend.cli.main import main
from backend.sites import default_site
from backend.store import open_store
from backend.store.factory import create_engine_for
from backend.store.tokens import hash_secret, open_token_registry
from tests.support.databases import sqlite_only

FACT = {
    "type": "WorkpieceRegistered",
    "time": "2024-10-01T06:00:00.000Z",
    "workpiece": "WP1",
    "x": 1.0,
    "y": 2.0,
}


@pytest.fixture
def url(database_url: str) -> str:
    """A migrated database of this test's own (``tests.support.databases``)."""
    return database_url


def token(*argv: str) -> int:
    return main(["users", "token", *argv])


def create(url: str, name: str, *scopes: str, capsys: pytest.CaptureFixture[str]) -> str:
    """Create a token through the command line; its secret."""
    options = [option for scope in scopes for option in ("--scope", scope)]
    assert token("create", "--name", name, *options, "--url", url) == 0
    return capsys.readouterr().out.strip()


def stored_rows(url: str) -> list[dict[str, object]]:
    engine = create_engine_for(url)
    try:
        with engine.connect() as connection:
            rows = connection.execute(sa.text("SELECT * FROM api_tokens")).mappings().all()
            return [dict(row) for row in rows]
    finally:
        engine.dispose()


def test_create_prints_the_secret_once_and_the_database_keeps_only_its_hash(
    url: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert token("create", "--name", "site-1-perception", "--scope", "ingest", "--url", url) == 0

    printed = capsys.readouterr()
    secret = printed.out.strip()
    assert printed.out == f"{secret}\n"  # alone on stdout: TOKEN=$(forgetrace users ...)
    assert "'site-1-perception'" in printed.err
    assert "only this once" in printed.err
    (row,) = stored_rows(url)
    assert row["secret_sha256"] == hash_secret(secret)
    assert all(secret not in str(value) for value in row.values())
    with open_token_registry(url) as registry:
        found = registry.lookup(secret)
    assert found is not None
    assert (found.name, found.scopes, found.active) == ("site-1-perception", ("ingest",), True)


def test_list_shows_names_scopes_and_dates_but_never_a_secret(
    url: str, capsys: pytest.CaptureFixture[str]
) -> None:
    worker = create(url, "site-1-perception", "ingest", capsys=capsys)
    reports = create(url, "monthly-report", "export", "ingest", capsys=capsys)

    assert token("list", "--url", url) == 0

    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["NAME", "SCOPES", "CREATED", "REVOKED"]
    assert [line.split()[:2] for line in lines[1:]] == [
        ["monthly-report", "ingest,export"],
        ["site-1-perception", "ingest"],
    ]
    listing = "\n".join(lines)
    for secret in (worker, reports):
        assert secret not in listing
        assert hash_secret(secret) not in listing


def test_a_revoked_token_stops_working_at_the_ingest_api(
    url: str, capsys: pytest.CaptureFixture[str]
) -> None:
    secret = create(url, "site-1-perception", "ingest", capsys=capsys)
    headers = {"Authorization": f"Bearer {secret}"}
    with (
        open_store(url) as store,
        open_token_registry(url) as registry,
        TestClient(create_app(store, default_site(), tokens=registry)) as client,
    ):
        assert client.post("/api/ingest/facts", json={"facts": [FACT]}, headers=headers).is_success

        assert token("revoke", "site-1-perception", "--url", url) == 0
        assert "revoked API token 'site-1-perception'" in capsys.readouterr().out

        answer = client.post("/api/ingest/facts", json={"facts": [FACT]}, headers=headers)
        assert answer.status_code == 401
    assert token("list", "--url", url) == 0
    (row,) = capsys.readouterr().out.splitlines()[1:]
    assert row.split()[3] != "-"  # the revocation's time


@sqlite_only
def test_revoking_twice_keeps_the_first_revocation(
    url: str, capsys: pytest.CaptureFixture[str]
) -> None:
    create(url, "w", "ingest", capsys=capsys)
    assert token("revoke", "w", "--url", url) == 0
    first = capsys.readouterr().out.split()[-1]

    assert token("revoke", "w", "--url", url) == 0

    assert capsys.readouterr().out == f"API token 'w' was already revoked at {first}\n"


@sqlite_only
def test_a_name_is_never_handed_out_twice_even_after_revocation(
    url: str, capsys: pytest.CaptureFixture[str]
) -> None:
    create(url, "w", "ingest", capsys=capsys)
    token("revoke", "w", "--url", url)
    capsys.readouterr()

    assert token("create", "--name", "w", "--scope", "ingest", "--url", url) == 1

    printed = capsys.readouterr()
    assert printed.out == ""
    assert "exists already" in printed.err
    assert len(stored_rows(url)) == 1


@sqlite_only
def test_revoking_an_unknown_token_names_it(url: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert token("revoke", "nobody", "--url", url) == 1

    assert "'nobody'" in capsys.readouterr().err


@sqlite_only
@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--name", "two words", "--scope", "ingest"], "token name"),
        (["--name", "w", "--scope", "admin"], "invalid choice: 'admin'"),
        (["--name", "w"], "--scope"),
    ],
)
def test_a_bad_name_or_scope_is_a_usage_error(
    url: str, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    try:
        code = token("create", *argv, "--url", url)
    except SystemExit as exit_:  # argparse's own refusals
        code = int(str(exit_.code))

    assert code == 2
    assert message in capsys.readouterr().err
    assert stored_rows(url) == []


@sqlite_only
def test_an_empty_list_says_how_to_create_one(url: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert token("list", "--url", url) == 0

    printed = capsys.readouterr()
    assert printed.out == ""
    assert "forgetrace users token create" in printed.err


@sqlite_only
def test_a_database_without_the_schema_says_what_to_run(
    empty_url: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert token("list", "--url", empty_url) == 1

    assert "forgetrace db upgrade" in capsys.readouterr().err


@sqlite_only
def test_the_url_defaults_to_the_environment(
    url: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("FORGETRACE_DATABASE_URL", url)

    assert token("create", "--name", "w", "--scope", "ingest") == 0

    assert [row["name"] for row in stored_rows(url)] == ["w"]


@pytest.fixture(autouse=True)
def _no_stray_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    """Only ``--url`` or what a test sets names the database, never the caller's shell."""
    monkeypatch.delenv("FORGETRACE_DATABASE_URL", raising=False)
