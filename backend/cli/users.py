"""``forgetrace users``: who may use the API: the people who sign in, and machines' API tokens.

    forgetrace users add USERNAME --role ROLE [--password-stdin] [--url URL]
    forgetrace users disable USERNAME [--url URL]
    forgetrace users list [--url URL]
    forgetrace users token create --name NAME --scope ingest|export|metrics [--scope ...] [--url U]
    forgetrace users token list [--url URL]
    forgetrace users token revoke NAME [--url URL]

ROLE is viewer (a supervisor), operator, manager or admin (``backend.api.roles``). ``add``
generates a strong password and prints it alone on standard output, once (the database
keeps only its argon2id hash); with ``--password-stdin`` it reads the password from the first
line of standard input instead (never from the command line, where ``ps`` and the shell's
history would show it) and prints nothing on standard output. ``disable`` ends every session
of the user at once and refuses their password from then on; the account stays on record, and
its name is never given to anyone else. ``list`` never shows a password or its hash.

``token create`` prints the new token's secret alone on standard output, once (so that
``TOKEN=$(forgetrace users token create ...)`` captures it) and what it created on standard
error; the database keeps only the secret's SHA-256, so a lost secret is replaced, not
recovered. ``token list`` never shows a secret; ``token revoke`` takes effect on the next
request.

The URL defaults to ``FORGETRACE_DATABASE_URL``, else the embedded SQLite file; the schema must
be current (``forgetrace db upgrade``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from backend.store.factory import DATABASE_URL_VARIABLE, DEFAULT_DATABASE_URL, database_url_from_env
from backend.store.tokens import SCOPES, ApiToken
from backend.store.users import ROLES, User


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "users",
        help="manage who may use the API (users who sign in, API tokens)",
        description=(
            "Manage who may use the API: the users who sign in with a password, and the "
            "bearer tokens that workers and scripts present."
        ),
    )
    kinds = parser.add_subparsers(dest="users_command", required=True, metavar="WHAT")
    url_help = f"database URL (default: ${DATABASE_URL_VARIABLE}, else {DEFAULT_DATABASE_URL})"

    add = kinds.add_parser(
        "add", help="add a user (a generated password is printed, shown only this once)"
    )
    add.add_argument("username", metavar="USERNAME")
    add.add_argument(
        "--role",
        required=True,
        choices=ROLES,
        help="viewer (supervisor), operator (commands), manager (exports), admin (users)",
    )
    add.add_argument(
        "--password-stdin",
        action="store_true",
        help="read the password from the first line of standard input instead of generating one",
    )
    add.add_argument("--url", help=url_help)
    add.set_defaults(handler=run_add)

    disable = kinds.add_parser("disable", help="disable a user and end all their sessions")
    disable.add_argument("username", metavar="USERNAME")
    disable.add_argument("--url", help=url_help)
    disable.set_defaults(handler=run_disable)

    users = kinds.add_parser("list", help="list users and their roles (never a password)")
    users.add_argument("--url", help=url_help)
    users.set_defaults(handler=run_list_users)

    token = kinds.add_parser(
        "token",
        help="API tokens for workers and tools",
        description="Bearer tokens for machine clients (perception workers, export scripts).",
    )
    actions = token.add_subparsers(dest="token_command", required=True, metavar="ACTION")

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
        help=(
            "what it may do (repeat for several): ingest facts and telemetry, export reports, "
            "scrape metrics"
        ),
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


def run_add(args: argparse.Namespace) -> int:
    from backend.store.errors import StoreError
    from backend.store.users import new_password, open_user_registry

    generated = not args.password_stdin
    password = new_password() if generated else sys.stdin.readline().rstrip("\r\n")
    try:
        with open_user_registry(args.url or database_url_from_env()) as registry:
            user = registry.add(args.username, args.role, password)
    except ValueError as exc:
        return _fail("add", str(exc), code=2)
    except StoreError as exc:
        return _fail("add", str(exc))
    added = f"added {user.role} {user.username!r}"
    if generated:
        print(password)
        added += ": the password above is shown only this once; give it to them in person"
    print(added, file=sys.stderr)
    return 0


def run_disable(args: argparse.Namespace) -> int:
    from backend.domain.timestamps import format_time
    from backend.store.errors import StoreError
    from backend.store.users import open_user_registry

    try:
        with open_user_registry(args.url or database_url_from_env()) as registry:
            disabled = registry.disable(args.username)
    except StoreError as exc:
        return _fail("disable", str(exc))
    user = disabled.user
    assert user.disabled is not None
    when = format_time(user.disabled)
    if disabled.already:
        print(f"user {user.username!r} was already disabled at {when}")
    else:
        ended = disabled.sessions_ended
        print(
            f"disabled user {user.username!r} at {when}; "
            f"{ended} session{'' if ended == 1 else 's'} ended"
        )
    return 0


def run_list_users(args: argparse.Namespace) -> int:
    from backend.store.errors import StoreError
    from backend.store.users import open_user_registry

    try:
        with open_user_registry(args.url or database_url_from_env()) as registry:
            users = registry.users()
    except StoreError as exc:
        return _fail("list", str(exc))
    if not users:
        print(
            "no users (add one with `forgetrace users add USERNAME --role ROLE`)", file=sys.stderr
        )
        return 0
    print(_users_table(users))
    return 0


def run_create(args: argparse.Namespace) -> int:
    from backend.store.errors import StoreError
    from backend.store.tokens import open_token_registry

    try:
        with open_token_registry(args.url or database_url_from_env()) as registry:
            issued = registry.create(args.name, args.scopes)
    except ValueError as exc:
        return _fail("token create", str(exc), code=2)
    except StoreError as exc:
        return _fail("token create", str(exc))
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
        return _fail("token list", str(exc))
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
        return _fail("token revoke", str(exc))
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
    return _aligned(header, rows)


def _users_table(users: list[User]) -> str:
    from backend.domain.timestamps import format_time

    header = ("USERNAME", "ROLE", "CREATED", "DISABLED")
    rows = [
        (
            user.username,
            user.role,
            format_time(user.created),
            "-" if user.disabled is None else format_time(user.disabled),
        )
        for user in users
    ]
    return _aligned(header, rows)


def _aligned(header: tuple[str, ...], rows: Sequence[tuple[str, ...]]) -> str:
    widths = [max(len(row[i]) for row in [header, *rows]) for i in range(len(header))]
    lines = []
    for row in [header, *rows]:
        cells = (cell.ljust(width) for cell, width in zip(row, widths, strict=True))
        lines.append("  ".join(cells).rstrip())
    return "\n".join(lines)


def _fail(command: str, message: str, code: int = 1) -> int:
    print(f"forgetrace users {command}: {message}", file=sys.stderr)
    return code
