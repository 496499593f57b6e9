"""``forgetrace users add|disable|list`` (backend/cli/users.py) on a real database.

A generated password is printed once, alone on standard output, and the database keeps only
its argon2id hash; a chosen one comes from standard input, never the command line. ``disable``
ends the user's sessions at the API at once. ``users token ...`` is
tests/integration/test_users_cli.py's.
"""

from __future__ import annotations

import io

import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient

from backend.api.app import create_app
from backend.cli.main import main
from backend.sites import default_site
from backend.store import open_store
from backend.store.factory import create_engine_for
from backend.store.users import open_user_registry
from tests.support.databases import sqlite_only

CHOSEN = "tongs and hammer 1200C"


@pytest.fixture
def url(database_url: str) -> str:
    """A migrated database of this test's own (``tests.support.databases``)."""
    return database_url


@pytest.fixture(autouse=True)
def _no_stray_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    """Only ``--url`` or what a test sets names the database, never the caller's shell."""
    monkeypatch.delenv("FORGETRACE_DATABASE_URL", raising=False)


def users(*argv: str) -> int:
    return main(["users", *argv])


def add(url: str, username: str, role: str, capsys: pytest.CaptureFixture[str]) -> str:
    """Add a user through the command line; the generated password."""
    assert users("add", username, "--role", role, "--url", url) == 0
    return capsys.readouterr().out.strip()


def typed(monkeypatch: pytest.MonkeyPatch, text: str) -> None:
    """What the administrator pipes into the command."""
    monkeypatch.setattr("sys.stdin", io.StringIO(text))


def stored_users(url: str) -> list[dict[str, object]]:
    engine = create_engine_for(url)
    try:
        with engine.connect() as connection:
            rows = connection.execute(sa.text("SELECT * FROM users")).mappings().all()
            return [dict(row) for row in rows]
    finally:
        engine.dispose()


def test_add_prints_a_generated_password_once_and_keeps_only_its_hash(
    url: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert users("add", "anna", "--role", "operator", "--url", url) == 0

    printed = capsys.readouterr()
    password = printed.out.strip()
    assert printed.out == f"{password}\n"  # alone on stdout: PASSWORD=$(forgetrace users add ...)
    assert len(password) >= 24
    assert "added operator 'anna'" in printed.err
    assert "only this once" in printed.err
    (row,) = stored_users(url)
    assert str(row["password_hash"]).startswith("$argon2id$")
    assert all(password not in str(value) for value in row.values())
    with open_user_registry(url) as registry:
        signed = registry.authenticate("anna", password)
    assert signed is not None
    assert signed.role == "operator"


def test_disable_ends_the_users_sessions_at_the_api_at_once(
    url: str, capsys: pytest.CaptureFixture[str]
) -> None:
    password = add(url, "anna", "viewer", capsys)
    with (
        open_store(url) as store,
        open_user_registry(url) as registry,
        TestClient(create_app(store, default_site(), users=registry)) as client,
    ):
        credentials = {"username": "anna", "password": password}
        assert client.post("/api/session", json=credentials).status_code == 200
        assert client.get("/api/state").status_code == 200

        assert users("disable", "anna", "--url", url) == 0
        assert "1 session ended" in capsys.readouterr().out

        assert client.get("/api/state").status_code == 401
        assert client.post("/api/session", json=credentials).status_code == 401
    assert users("list", "--url", url) == 0
    (row,) = capsys.readouterr().out.splitlines()[1:]
    assert row.split()[3] != "-"  # when it was disabled


@sqlite_only
def test_a_password_can_come_from_standard_input_and_is_then_not_printed(
    url: str, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    typed(monkeypatch, f"{CHOSEN}\n")

    assert users("add", "piotr", "--role", "manager", "--password-stdin", "--url", url) == 0

    printed = capsys.readouterr()
    assert printed.out == ""
    assert "added manager 'piotr'" in printed.err
    with open_user_registry(url) as registry:
        assert registry.authenticate("piotr", CHOSEN) is not None


@sqlite_only
def test_a_short_password_from_standard_input_is_refused(
    url: str, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    typed(monkeypatch, "hunter2\n")

    assert users("add", "piotr", "--role", "viewer", "--password-stdin", "--url", url) == 2

    assert "at least 12 characters" in capsys.readouterr().err
    assert stored_users(url) == []


@sqlite_only
def test_list_shows_names_roles_and_dates_but_never_a_password_or_hash(
    url: str, capsys: pytest.CaptureFixture[str]
) -> None:
    passwords = [add(url, "zofia", "admin", capsys), add(url, "anna", "viewer", capsys)]

    assert users("list", "--url", url) == 0

    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["USERNAME", "ROLE", "CREATED", "DISABLED"]
    assert [line.split()[:2] for line in lines[1:]] == [["anna", "viewer"], ["zofia", "admin"]]
    assert [line.split()[3] for line in lines[1:]] == ["-", "-"]
    listing = "\n".join(lines)
    assert "argon2" not in listing
    assert all(password not in listing for password in passwords)


@sqlite_only
def test_a_name_is_never_given_out_twice(url: str, capsys: pytest.CaptureFixture[str]) -> None:
    add(url, "anna", "viewer", capsys)
    users("disable", "anna", "--url", url)
    capsys.readouterr()

    assert users("add", "Anna", "--role", "admin", "--url", url) == 1

    printed = capsys.readouterr()
    assert printed.out == ""
    assert "exists already" in printed.err
    assert len(stored_users(url)) == 1


@sqlite_only
def test_disabling_twice_keeps_the_first_time(url: str, capsys: pytest.CaptureFixture[str]) -> None:
    add(url, "anna", "viewer", capsys)
    assert users("disable", "anna", "--url", url) == 0
    first = capsys.readouterr().out.split()[4].rstrip(";")

    assert users("disable", "anna", "--url", url) == 0

    assert capsys.readouterr().out == f"user 'anna' was already disabled at {first}\n"


@sqlite_only
@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["add", "two words", "--role", "viewer"], "username"),
        (["add", "anna", "--role", "root"], "invalid choice: 'root'"),
        (["add", "anna"], "--role"),
    ],
)
def test_a_bad_name_or_role_is_a_usage_error(
    url: str, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    try:
        code = users(*argv, "--url", url)
    except SystemExit as exit_:  # argparse's own refusals
        code = int(str(exit_.code))

    assert code == 2
    assert message in capsys.readouterr().err
    assert stored_users(url) == []


@sqlite_only
def test_disabling_an_unknown_user_names_them(url: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert users("disable", "nobody", "--url", url) == 1

    assert "'nobody'" in capsys.readouterr().err


@sqlite_only
def test_an_empty_list_says_how_to_add_a_user(url: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert users("list", "--url", url) == 0

    printed = capsys.readouterr()
    assert printed.out == ""
    assert "forgetrace users add" in printed.err


@sqlite_only
def test_a_database_without_the_schema_says_what_to_run(
    empty_url: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert users("list", "--url", empty_url) == 1

    assert "forgetrace db upgrade" in capsys.readouterr().err
