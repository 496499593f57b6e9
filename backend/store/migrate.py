"""Schema migrations, run from code: ``forgetrace db upgrade`` and ``open_store(migrate=True)``.

Alembic is configured here, with ``script_location`` the installed ``migrations`` package, so
nothing depends on an ``alembic.ini`` in the working directory. The whole upgrade runs in one
transaction (SQLite's DDL is transactional too, since the store's engine issues BEGIN itself)
that first serialises against other upgraders: BEGIN IMMEDIATE on SQLite, a transaction-level
advisory lock on PostgreSQL. Two processes starting at once thus migrate once, not collide.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import sqlalchemy as sa
from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from alembic.util import CommandError
from sqlalchemy.engine import URL, Connection, Engine

import migrations
from backend.store.errors import StoreError
from backend.store.factory import create_engine_for
from backend.store.sql import translate
from backend.store.sqlite import BEGIN_OPTION

# Any constant will do; it only has to be the same for every forgetrace process.
_POSTGRES_MIGRATION_LOCK = 0x666F7267  # "forg"


def migrations_folder() -> Path:
    # The package's folder on disk; __path__ also works while an editable install that
    # predates migrations/__init__.py still maps it as a namespace package.
    return Path(next(iter(migrations.__path__)))


def alembic_config() -> Config:
    config = Config()
    config.set_main_option("script_location", str(migrations_folder()))
    return config


def head_revision() -> str:
    head = ScriptDirectory.from_config(alembic_config()).get_current_head()
    if head is None:
        raise StoreError(f"no migrations found in {migrations_folder()}")
    return head


@contextmanager
def migration_connection(url: str | URL) -> Iterator[Connection]:
    """A connection in a transaction that no other upgrader can run beside; commits on exit."""
    engine = create_engine_for(url)
    try:
        with _serialised(engine) as connection:
            yield connection
    finally:
        engine.dispose()


@contextmanager
def _serialised(engine: Engine) -> Iterator[Connection]:
    shown = engine.url.render_as_string(hide_password=True)
    try:
        with engine.connect() as connection:
            if engine.dialect.name == "sqlite":
                connection.execution_options(**{BEGIN_OPTION: "IMMEDIATE"})
            with connection.begin():
                if engine.dialect.name == "postgresql":
                    connection.execute(
                        sa.text("SELECT pg_advisory_xact_lock(:key)"),
                        {"key": _POSTGRES_MIGRATION_LOCK},
                    )
                yield connection
    except sa.exc.SQLAlchemyError as exc:
        raise translate(exc, shown, "migrating the schema") from exc
    except CommandError as exc:
        raise StoreError(f"migrating {shown}: {exc}") from exc


def upgrade_on(connection: Connection, revision: str = "head") -> None:
    """Run the revisions up to ``revision`` on a connection whose transaction the caller owns."""
    config = alembic_config()
    config.attributes["connection"] = connection
    command.upgrade(config, revision)


def upgrade_engine(engine: Engine, revision: str = "head") -> None:
    with _serialised(engine) as connection:
        upgrade_on(connection, revision)


def upgrade(url: str | URL, revision: str = "head") -> str | None:
    """Bring the database at ``url`` to ``revision`` (default: the latest); returns where it is."""
    with migration_connection(url) as connection:
        upgrade_on(connection, revision)
        return MigrationContext.configure(connection).get_current_revision()


def current_revision(url: str | URL) -> str | None:
    """The database's revision, or None for a database without the schema."""
    engine = create_engine_for(url)
    shown = engine.url.render_as_string(hide_password=True)
    try:
        with engine.connect() as connection:
            return MigrationContext.configure(connection).get_current_revision()
    except sa.exc.SQLAlchemyError as exc:
        raise translate(exc, shown, "reading the schema revision") from exc
    finally:
        engine.dispose()
