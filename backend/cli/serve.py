"""``forgetrace serve [--host H] [--port P] [--log-format json|text]``: the API on the store
the settings name.

Logs go to stderr as JSON lines by default (``backend.logs``), for a plant's log collector;
``--log-format text`` is for a person at a terminal. Either way credentials in URLs are
redacted and no request's query string or headers are written.
"""

from __future__ import annotations

import argparse

from backend.cli.common import UsageError, fail, site_from_option
from backend.logs import LOG_FORMATS, configure_logging
from backend.settings import load_settings


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser("serve", help="run the API on the configured store")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8000)
    parser.add_argument(
        "--log-format",
        choices=LOG_FORMATS,
        default="json",
        help="stderr log lines: json (one object a line, the default) or text",
    )
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from backend.api.app import WEB_APP, create_app
    from backend.api.serving import serve
    from backend.store import open_store
    from backend.store.migrate import upgrade
    from backend.store.tokens import open_token_registry
    from backend.store.users import SessionPolicy, open_user_registry

    configure_logging(args.log_format)
    settings = load_settings()
    try:
        site = site_from_option(str(settings.site) if settings.site else None)
    except UsageError as exc:
        return fail(str(exc))
    upgrade(settings.database_url)
    store = open_store(settings.database_url)
    tokens = open_token_registry(settings.database_url)
    policy = SessionPolicy(
        idle_timeout_s=settings.session_idle_timeout_s,
        absolute_timeout_s=settings.session_absolute_timeout_s,
    )
    users = open_user_registry(settings.database_url, policy=policy)
    app = create_app(
        store,
        site,
        snapshot_every=settings.snapshot_every,
        tokens=tokens,
        users=users,
        web_app=settings.web_app or WEB_APP,
    )
    try:
        serve(app, host=args.host, port=args.port, log_level="info", own_logging=True)
    except KeyboardInterrupt:
        # uvicorn re-raises Ctrl-C once it has shut down cleanly: not a crash to print.
        return 130
    finally:
        users.close()
        tokens.close()
        store.close()
    return 0
