"""The store's tables, as SQLAlchemy Core metadata (the Alembic revisions create them).

``events`` is the log (DESIGN.md principle 1): one row per recorded fact, ``position`` dense
and gap-free from 1 in commit order, ``event_id`` unique for idempotent appends, times as
milliseconds since the Unix epoch (``backend.domain.timestamps.to_ms``) so that both engines
sort and compare them the same way, ``data`` the fact's canonical JSON. Triggers created by the
migration refuse UPDATE, DELETE and (PostgreSQL) TRUNCATE on it.

``crane_positions`` is telemetry (principle 3): high volume, prunable and downsampled after a
retention period, so it deliberately has no append-only triggers. One row per crane and
millisecond: a resent position is the same row.

``api_tokens`` holds the bearer tokens that workers present to the ingest API: a name, the
scopes it grants, the SHA-256 of its secret (never the secret), when it was created and, once
revoked, when. A name is never reused, so a revoked token stays on record under its name.

``SCHEMA_REVISION`` is the Alembic revision this code reads and writes; ``open_store`` refuses
a database at any other revision (a test checks it is the migrations' head).
"""

from __future__ import annotations

import sqlalchemy as sa

SCHEMA_REVISION = "0002"

# SQLite makes a column declared exactly INTEGER PRIMARY KEY an alias of the rowid, so the log
# is stored in position order without a second index; BIGINT would not alias it.
Position = sa.BigInteger().with_variant(sa.Integer(), "sqlite")

metadata = sa.MetaData()

events = sa.Table(
    "events",
    metadata,
    sa.Column("position", Position, primary_key=True, autoincrement=False),
    sa.Column("event_id", sa.String(64), nullable=False),
    sa.Column("type", sa.String(32), nullable=False),
    sa.Column("time_ms", sa.BigInteger(), nullable=False),
    sa.Column("recorded_ms", sa.BigInteger(), nullable=False),
    sa.Column("data", sa.Text(), nullable=False),
    sa.UniqueConstraint("event_id", name="uq_events_event_id"),
    sa.CheckConstraint("position > 0", name="ck_events_position_positive"),
    # (time_ms, position) is the projection's fold order: the index serves it without a sort.
    sa.Index("ix_events_time_ms", "time_ms", "position"),
)

crane_positions = sa.Table(
    "crane_positions",
    metadata,
    sa.Column("crane", sa.String(64), primary_key=True),
    sa.Column("time_ms", sa.BigInteger(), primary_key=True),
    sa.Column("x", sa.Double(), nullable=False),
    sa.Column("y", sa.Double(), nullable=False),
    sa.Column("z", sa.Double(), nullable=False),
    sa.Column("region", sa.String(64), nullable=True),
    sa.Column("quality", sa.String(16), nullable=True),
    sa.Column("cameras", sa.Text(), nullable=True),
    sa.Column("residual_mm", sa.Double(), nullable=True),
)

api_tokens = sa.Table(
    "api_tokens",
    metadata,
    sa.Column("name", sa.String(64), primary_key=True),
    sa.Column("secret_sha256", sa.String(64), nullable=False),
    sa.Column("scopes", sa.String(200), nullable=False),
    sa.Column("created_ms", sa.BigInteger(), nullable=False),
    sa.Column("revoked_ms", sa.BigInteger(), nullable=True),
    sa.UniqueConstraint("secret_sha256", name="uq_api_tokens_secret_sha256"),
)
