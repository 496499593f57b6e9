"""``forgetrace db``: the event store's database.

    forgetrace db upgrade [--url URL]    create the schema, or migrate it to the latest revision
    forgetrace db current [--url URL]    print the database's schema revision

The URL defaults to ``FORGETRACE_DATABASE_URL``, else the embedded SQLite file
``sqlite:///var/forgetrace.db`` (its folder is created).
"""

from __future__ import annotations

import argparse
import sys

from backend.store.factory import DATABASE_URL_VARIABLE, DEFAULT_DATABASE_URL, database_url_from_env


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "db",
        help="manage the event store's database",
        description="Manage the event store's database (schema migrations).",
    )
    actions = parser.add_subparsers(dest="db_command", required=True, metavar="ACTION")
    url_help = (
        f"database URL (default: ${DATABASE_URL_VARIABLE}, else {DEFAULT_DATABASE_URL}), "
        "e.g. postgresql+psycopg://forgetrace@db:5432/forgetrace"
    )
    upgrade = actions.add_parser(
        "upgrade", help="create or migrate the schema to the latest revision"
    )
    upgrade.add_argument("--url", help=url_help)
    upgrade.set_defaults(handler=run_upgrade)
    current = actions.add_parser("current", help="print the database's schema revision")
    current.add_argument("--url", help=url_help)
    current.set_defaults(handler=run_current)


def run_upgrade(args: argparse.Namespace) -> int:
    from backend.store.errors import StoreError
    from backend.store.factory import parse_database_url
    from backend.store.migrate import upgrade

    url = args.url or database_url_from_env()
    try:
        shown = parse_database_url(url).render_as_string(hide_password=True)
        revision = upgrade(url)
    except StoreError as exc:
        print(f"forgetrace db upgrade: {exc}", file=sys.stderr)
        return 1
    print(f"{shown}: schema at revision {revision}")
    return 0


def run_current(args: argparse.Namespace) -> int:
    from backend.store.errors import StoreError
    from backend.store.factory import parse_database_url
    from backend.store.migrate import current_revision, head_revision

    url = args.url or database_url_from_env()
    try:
        shown = parse_database_url(url).render_as_string(hide_password=True)
        revision = current_revision(url)
        head = head_revision()
    except StoreError as exc:
        print(f"forgetrace db current: {exc}", file=sys.stderr)
        return 1
    if revision is None:
        print(f"{shown}: no schema (run `forgetrace db upgrade`)")
        return 1
    status = "up to date" if revision == head else f"behind the latest, {head}"
    print(f"{shown}: schema at revision {revision} ({status})")
    return 0 if revision == head else 1
