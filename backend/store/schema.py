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

``users`` are the people who sign in: a username, one role (viewer, operator, manager, admin),
the argon2id hash of the password (never the password), when the account was created and, once
disabled, when. ``user_sessions`` are their browser sessions: keyed by the SHA-256 of the
session secret that the cookie carries (never the secret), with when the session began, when it
was last seen and when it expires at the latest; ``ended_ms`` and ``ended_why`` record a logout,
a new login from the same browser, or the user being disabled. Both are ordinary state, updated
in place, and keep their rows: who could sign in, and when, stays on record.

``evidence`` keeps what perception saw when it recognised a primitive: per event id, camera and
kind (``crop``: the crane's crop the classifier saw, ``frame``: that camera's whole frame) one
JPEG, with the time it shows. Written once per key and never changed: a resend of the same
image stores nothing, other bytes under a taken key are refused.

``SCHEMA_REVISION`` is the Alembic revision this code reads and writes; ``open_store`` refuses
a database at any other revision (a test checks it is the migrations' head).
"""

from __future__ import annotations

import sqlalchemy as sa

SCHEMA_REVISION = "0004"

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

ROLE_NAMES = ("viewer", "operator", "manager", "admin")
"""Every role a user may hold, least to most trusted (``backend.store.users.ROLES``)."""

users = sa.Table(
    "users",
    metadata,
    sa.Column("username", sa.String(64), primary_key=True),
    sa.Column("role", sa.String(16), nullable=False),
    sa.Column("password_hash", sa.String(512), nullable=False),
    sa.Column("created_ms", sa.BigInteger(), nullable=False),
    sa.Column("disabled_ms", sa.BigInteger(), nullable=True),
    sa.CheckConstraint(
        "role IN ('viewer', 'operator', 'manager', 'admin')", name="ck_users_role_known"
    ),
)

user_sessions = sa.Table(
    "user_sessions",
    metadata,
    sa.Column("session_sha256", sa.String(64), primary_key=True),
    sa.Column(
        "username",
        sa.String(64),
        sa.ForeignKey("users.username", name="fk_user_sessions_username"),
        nullable=False,
    ),
    sa.Column("created_ms", sa.BigInteger(), nullable=False),
    sa.Column("last_seen_ms", sa.BigInteger(), nullable=False),
    sa.Column("expires_ms", sa.BigInteger(), nullable=False),
    sa.Column("ended_ms", sa.BigInteger(), nullable=True),
    sa.Column("ended_why", sa.String(16), nullable=True),
    # Disabling a user ends all of their sessions: the index finds them without a scan.
    sa.Index("ix_user_sessions_username", "username"),
)


evidence = sa.Table(
    "evidence",
    metadata,
    sa.Column("event_id", sa.String(64), primary_key=True),
    sa.Column("camera", sa.String(64), primary_key=True),
    sa.Column("kind", sa.String(8), primary_key=True),
    sa.Column("time_ms", sa.BigInteger(), nullable=False),
    sa.Column("jpeg", sa.LargeBinary(), nullable=False),
    sa.Column("stored_ms", sa.BigInteger(), nullable=False),
)
