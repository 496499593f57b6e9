"""Opening a store: URLs, the schema revision, and migrations that match the tables in code."""

from __future__ import annotations

from pathlib import Path

import pytest
import sqlalchemy as sa
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext

from backend.store import SchemaNotReady, StoreUnavailable, UnsupportedURL, open_store
from backend.store.factory import create_engine_for
from backend.store.migrate import current_revision, head_revision, upgrade
from backend.store.schema import SCHEMA_REVISION, metadata
from tests.integration.store.builders import workpieces


def test_the_code_reads_the_schema_the_latest_migration_writes() -> None:
    assert head_revision() == SCHEMA_REVISION


def test_a_database_without_the_schema_is_refused_with_what_to_run(empty_url: str) -> None:
    with pytest.raises(SchemaNotReady, match="forgetrace db upgrade"):
        open_store(empty_url)


def test_upgrade_creates_tables_matching_the_metadata_in_code(store_url: str) -> None:
    engine = create_engine_for(store_url)
    try:
        with engine.connect() as connection:
            differences = compare_metadata(MigrationContext.configure(connection), metadata)
    finally:
        engine.dispose()

    assert differences == []


def test_upgrade_is_idempotent(store_url: str) -> None:
    assert upgrade(store_url) == SCHEMA_REVISION
    assert current_revision(store_url) == SCHEMA_REVISION


def test_a_store_can_migrate_on_opening(empty_url: str) -> None:
    with open_store(empty_url, migrate=True) as store:
        assert store.append(workpieces(2)).head == 2


def test_an_in_memory_sqlite_store_for_single_process_use() -> None:
    with open_store("sqlite://", migrate=True) as store:
        store.append(workpieces(3))
        assert store.wait_for(0, timeout_s=1) == 3
        assert len(store.read()) == 3


def test_a_database_at_another_revision_is_refused(store_url: str) -> None:
    engine = create_engine_for(store_url)
    try:
        with engine.begin() as connection:
            connection.execute(sa.text("UPDATE alembic_version SET version_num = '9999'"))
    finally:
        engine.dispose()

    with pytest.raises(SchemaNotReady, match="revision 9999"):
        open_store(store_url)


def test_a_sqlite_file_gets_its_folder(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path}/deep/er/events.db"

    upgrade(url)

    assert (tmp_path / "deep" / "er" / "events.db").is_file()


@pytest.mark.parametrize(
    "url", ["mysql://forgetrace@db/forgetrace", "postgresql+psycopg2://u@h/d", "not a url"]
)
def test_urls_for_engines_without_an_adapter_are_refused(url: str) -> None:
    with pytest.raises(UnsupportedURL):
        open_store(url)


def test_an_unreachable_server_is_store_unavailable_and_the_password_stays_hidden() -> None:
    with pytest.raises(StoreUnavailable) as raised:
        open_store("postgresql://forgetrace:s3cret@127.0.0.1:1/forgetrace")

    assert "s3cret" not in str(raised.value)
    assert "127.0.0.1" in str(raised.value)


def test_the_url_a_store_shows_hides_the_password(postgres_url: str) -> None:
    upgrade(postgres_url)
    # The test server trusts 127.0.0.1, so any password is accepted (and must not be shown).
    with_password = sa.make_url(postgres_url).set(password="s3cret")

    with open_store(with_password) as store:
        assert "s3cret" not in store.url
        assert "s3cret" not in repr(store)
        assert "***" in store.url
