"""``forgetrace users``: who may use the API. For now the API tokens that workers present.

    forgetrace users token create --name NAME --scope ingest [--scope export] [--url URL]
    forgetrace users token list [--url URL]
    forgetrace users token revoke NAME [--url URL]

``create`` prints the new token's secret alone on standard output, once (so that
``TOKEN=$(forgetrace users token create ...)`` captures it) and what it created on standard
error; the database keeps only the secret's SHA-256, so a lost secret is replaced, not
recovered. ``list`` never shows a secret. ``revoke`` takes effect on the next request.

The URL defaults to ``FORGETRACE_DATABASE_URL``, else the embedded SQLite file; the schema must
be current (``forgetrace db upgrade``). User accounts (``users add``, ``users disable``) will
join ``token`` as sibling actions.
"""

from __future__ import annotations

import argparse
import sys

from backend.store.factory import DATABASE_URL_VARIABLE, DEFAULT_DATABASE_URL, database_url_from_env
from backend.store.tokens import SCOPES, ApiToken


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "users",
        help="manage who may use the API (worker tokens)",
        description="Manage who may use the API: the bearer tokens that workers present.",
    )
    kinds = parser.add_subparsers(dest="users_command", required=True, metavar="WHAT")
    token = kinds.add_parser(
        "token",
        help="API tokens for workers and tools",
        description="Bearer tokens for machine clients (perception workers, export scripts).",
    )
    actions = token.add_subparsers(dest="token_command", required=True, metavar="ACTION")
    url_help = f"database URL (default: ${DATABASE_URL_VARIABLE}, else {DEFAULT_DATABASE_URL})"

    create = actions.add_parser(
        "create", help="create a token and print its secret (shown only this once)"
    )
    create.add_argument("--name", required=True, help="who holds it, e.g. site-1-perception")
    create.add_argument(
        "--scope",
        dest="scopes",
        action="append",
        required=True,
        choices=SCOPES,
        help="what it may do (repeat for several): ingest facts and telemetry, export reports",
    )
    create.add_argument("--url", help=url_help)
    create.set_defaults(handler=run_create)

    listing = actions.add_parser("list", help="list tokens (never their secrets)")
    listing.add_argument("--url", help=url_help)
    listing.set_defaults(handler=run_list)

    revoke = actions.add_parser("revoke", help="revoke a token: its secret stops working")
    revoke.add_argument("name", metavar="NAME")
    revoke.add_argument("--url", help=url_help)
    revoke.set_defaults(handler=run_revoke)


def run_create(args: argparse.Namespace) -> int:
    from backend.store.errors import StoreError
    from backend.store.tokens import open_token_registry

    try:
        with open_token_registry(args.url or database_url_from_env()) as registry:
            issued = registry.create(args.name, args.scopes)
    except ValueError as exc:
        return _fail("create", str(exc), code=2)
    except StoreError as exc:
        return _fail("create", str(exc))
    print(issued.secret)
    print(
        f"created API token {issued.token.name!r} ({', '.join(issued.token.scopes)}): the secret "
        "above is shown only this once; give it to the worker as its bearer token",
        file=sys.stderr,
    )
    return 0


def run_list(args: argparse.Namespace) -> int:
    from backend.store.errors import StoreError
    from backend.store.tokens import open_token_registry

    try:
        with open_token_registry(args.url or database_url_from_env()) as registry:
            tokens = registry.tokens()
    except StoreError as exc:
        return _fail("list", str(exc))
    if not tokens:
        print("no API tokens (create one with `forgetrace users token create`)", file=sys.stderr)
        return 0
    print(_table(tokens))
    return 0


def run_revoke(args: argparse.Namespace) -> int:
    from backend.domain.timestamps import format_time
    from backend.store.errors import StoreError
    from backend.store.tokens import open_token_registry

    try:
        with open_token_registry(args.url or database_url_from_env()) as registry:
            before = registry.get(args.name)
            token = registry.revoke(args.name)
    except StoreError as exc:
        return _fail("revoke", str(exc))
    assert token.revoked is not None
    when = format_time(token.revoked)
    if before.revoked is not None:
        print(f"API token {token.name!r} was already revoked at {when}")
    else:
        print(f"revoked API token {token.name!r} at {when}")
    return 0


def _table(tokens: list[ApiToken]) -> str:
    from backend.domain.timestamps import format_time

    header = ("NAME", "SCOPES", "CREATED", "REVOKED")
    rows = [
        (
            token.name,
            ",".join(token.scopes),
            format_time(token.created),
            "-" if token.revoked is None else format_time(token.revoked),
        )
        for token in tokens
    ]
    widths = [max(len(row[i]) for row in [header, *rows]) for i in range(len(header))]
    lines = []
    for row in [header, *rows]:
        cells = (cell.ljust(width) for cell, width in zip(row, widths, strict=True))
        lines.append("  ".join(cells).rstrip())
    return "\n".join(lines)


def _fail(action: str, message: str, code: int = 1) -> int:
    print(f"forgetrace users token {action}: {message}", file=sys.stderr)
    return code
