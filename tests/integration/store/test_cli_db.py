"""``forgetrace db upgrade`` and ``db current`` (backend/cli/db.py)."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from backend.cli import db
from backend.store import open_store
from backend.store.schema import SCHEMA_REVISION


def run(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="forgetrace")
    db.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["db", *argv])
    code: int = args.handler(args)
    return code


def test_upgrade_migrates_the_database_the_url_names(
    empty_url: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert run("upgrade", "--url", empty_url) == 0

    assert f"schema at revision {SCHEMA_REVISION}" in capsys.readouterr().out
    with open_store(empty_url) as store:
        assert store.head() == 0
    assert run("current", "--url", empty_url) == 0
    assert "up to date" in capsys.readouterr().out


def test_the_url_defaults_to_the_environment(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    url = f"sqlite:///{tmp_path}/from-env.db"
    monkeypatch.setenv("FORGETRACE_DATABASE_URL", url)

    assert run("upgrade") == 0

    assert (tmp_path / "from-env.db").is_file()


def test_without_configuration_it_is_the_embedded_file_under_var(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("FORGETRACE_DATABASE_URL", raising=False)
    monkeypatch.chdir(tmp_path)

    assert run("upgrade") == 0

    assert (tmp_path / "var" / "forgetrace.db").is_file()


def test_current_says_when_there_is_no_schema_yet(
    empty_url: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert run("current", "--url", empty_url) == 1
    assert "no schema" in capsys.readouterr().out


def test_a_bad_url_is_a_message_and_exit_code_not_a_traceback(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert run("upgrade", "--url", "mysql://x@y/z") == 1
    assert "cannot open mysql://x@y/z" in capsys.readouterr().err
