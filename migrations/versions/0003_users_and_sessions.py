"""Users who sign in with a password, and their browser sessions.

Revision ID: 0003
Revises: 0002
Create Date: 2024-10-15 00:00:00

``users``: one row per account, keyed by username, with its role (a CHECK constraint keeps it
to viewer, operator, manager or admin), the argon2id hash of its password (PHC string form, as
pwdlib writes it), when it was created and, once disabled, when.

``user_sessions``: one row per sign-in, keyed by the SHA-256 (hex) of the session secret the
browser's cookie carries; the secret itself is never stored, so a copy of the database cannot
be used to take over a session. ``expires_ms`` is the absolute end (the login's time plus the
absolute timeout); the inactivity timeout is checked against ``last_seen_ms``. ``ended_ms`` and
``ended_why`` are set once, at logout, at a new login from the same browser, or when the user
is disabled. Rows stay after they end: the record of who was signed in, and when, survives.

Both tables are ordinary state, updated in place: no append-only triggers.
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "users",
        sa.Column("username", sa.String(64), primary_key=True),
        sa.Column("role", sa.String(16), nullable=False),
        sa.Column("password_hash", sa.String(512), nullable=False),
        sa.Column("created_ms", sa.BigInteger(), nullable=False),
        sa.Column("disabled_ms", sa.BigInteger(), nullable=True),
        sa.CheckConstraint(
            "role IN ('viewer', 'operator', 'manager', 'admin')", name="ck_users_role_known"
        ),
    )
    op.create_table(
        "user_sessions",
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
    )
    op.create_index("ix_user_sessions_username", "user_sessions", ["username"])


def downgrade() -> None:
    op.drop_index("ix_user_sessions_username", table_name="user_sessions")
    op.drop_table("user_sessions")
    op.drop_table("users")
