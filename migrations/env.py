"""Alembic's environment: run the revisions on the connection ``backend.store.migrate`` lends.

``backend.store.migrate.upgrade`` opens the engine itself (with the store's SQLite pragmas and
PostgreSQL settings), starts one transaction, serialises concurrent upgraders and hands the
connection over in ``config.attributes["connection"]``. Run by hand (``alembic -c
migrations/alembic.ini -x url=... upgrade head``) it does the same through that function, and
``--sql`` writes the DDL for the URL's dialect instead of running it.
"""

from __future__ import annotations

from logging.config import fileConfig

from alembic import context
from sqlalchemy.engine import Connection

from backend.store.schema import metadata

config = context.config
if config.config_file_name is not None:  # run by hand with alembic.ini: its logging setup
    fileConfig(config.config_file_name, disable_existing_loggers=False)


def _url() -> str:
    from backend.store.factory import database_url_from_env

    given = context.get_x_argument(as_dictionary=True).get("url")
    return given or config.get_main_option("sqlalchemy.url") or database_url_from_env()


def _run_offline() -> None:
    context.configure(url=_url(), target_metadata=metadata, literal_binds=True)
    with context.begin_transaction():
        context.run_migrations()


def _run_online() -> None:
    connection = config.attributes.get("connection")
    if connection is None:
        # Alembic's own command line: the same engine, lock and transaction as
        # `forgetrace db upgrade`.
        from backend.store.migrate import migration_connection

        with migration_connection(_url()) as own:
            _run_on(own)
        return
    _run_on(connection)


def _run_on(connection: Connection) -> None:
    context.configure(connection=connection, target_metadata=metadata)
    with context.begin_transaction():
        context.run_migrations()


if context.is_offline_mode():
    _run_offline()
else:
    _run_online()
