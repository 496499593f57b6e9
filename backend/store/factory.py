"""Opening a store from a database URL: the adapter is picked by the URL's scheme.

    sqlite:///var/forgetrace.db                       a file (its folder is created)
    sqlite://                                         in memory (tests, one process)
    postgresql+psycopg://user:pass@host:5432/db       PostgreSQL through psycopg 3
    postgresql://...                                  the same (psycopg is the only driver)

Without configuration the URL is ``FORGETRACE_DATABASE_URL``, else ``DEFAULT_DATABASE_URL``
(an embedded SQLite file under ./var, DESIGN.md principle 6).
"""

from __future__ import annotations

import os

import sqlalchemy as sa
from sqlalchemy.engine import URL, Engine, make_url

from backend.store.base import EventStore
from backend.store.errors import UnsupportedURL
from backend.store.postgres import PostgresEventStore, create_postgres_engine
from backend.store.sql import Clock
from backend.store.sqlite import SqliteEventStore, create_sqlite_engine

DATABASE_URL_VARIABLE = "FORGETRACE_DATABASE_URL"
DEFAULT_DATABASE_URL = "sqlite:///var/forgetrace.db"


def database_url_from_env() -> str:
    return os.environ.get(DATABASE_URL_VARIABLE) or DEFAULT_DATABASE_URL


def parse_database_url(url: str | URL) -> URL:
    """The URL with its driver made explicit; ``UnsupportedURL`` for anything we cannot open."""
    try:
        parsed = make_url(url)
    except sa.exc.ArgumentError as exc:
        raise UnsupportedURL(f"not a database URL: {exc}") from exc
    backend, driver = parsed.get_backend_name(), parsed.get_driver_name()
    if backend == "sqlite" and driver == "pysqlite":
        return parsed
    if backend == "postgresql" and (driver == "psycopg" or parsed.drivername == "postgresql"):
        return parsed.set(drivername="postgresql+psycopg")
    shown = parsed.render_as_string(hide_password=True)
    raise UnsupportedURL(
        f"cannot open {shown}: use sqlite:///PATH or postgresql+psycopg://USER@HOST/DATABASE"
    )


def create_engine_for(url: str | URL) -> Engine:
    """An engine configured the way the store uses it (pragmas, pool, pre-ping)."""
    parsed = parse_database_url(url)
    if parsed.get_backend_name() == "sqlite":
        return create_sqlite_engine(parsed)
    return create_postgres_engine(parsed)


def open_store(
    url: str | URL | None = None,
    *,
    clock: Clock | None = None,
    poll_interval_s: float | None = None,
    migrate: bool = False,
) -> EventStore:
    """Open the event store at ``url`` (default: from the environment).

    ``clock`` supplies ``recorded`` times (default: the real UTC time). ``poll_interval_s``
    is how often waiters re-read the head for appends made by other processes (SQLite) or
    missed notifications (PostgreSQL). ``migrate`` upgrades the schema first (the embedded
    demo does); otherwise a database not at the current revision raises ``SchemaNotReady``.
    """
    parsed = parse_database_url(url if url is not None else database_url_from_env())
    engine = create_engine_for(parsed)
    if migrate:
        from backend.store.migrate import upgrade_engine

        try:
            upgrade_engine(engine)
        except BaseException:
            engine.dispose()
            raise
    if parsed.get_backend_name() == "sqlite":
        return SqliteEventStore(parsed, clock=clock, poll_interval_s=poll_interval_s, engine=engine)
    return PostgresEventStore(parsed, clock=clock, poll_interval_s=poll_interval_s, engine=engine)
