"""Bearer tokens for the workers that post to the ingest API.

Revision ID: 0002
Revises: 0001
Create Date: 2024-10-08 00:00:00

One row per token, keyed by its name. The secret itself is never stored: only its SHA-256
(hex), which the API looks a presented token up by. ``scopes`` is a space-separated, sorted
list (``ingest``, ``export``). ``revoked_ms`` is set once, when the token is revoked; the row
stays, so a name is never handed out twice and the record of who could write survives.

The table is ordinary state, not the event log: revoking a token updates its row, so it has no
append-only triggers.
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "api_tokens",
        sa.Column("name", sa.String(64), primary_key=True),
        sa.Column("secret_sha256", sa.String(64), nullable=False),
        sa.Column("scopes", sa.String(200), nullable=False),
        sa.Column("created_ms", sa.BigInteger(), nullable=False),
        sa.Column("revoked_ms", sa.BigInteger(), nullable=True),
        sa.UniqueConstraint("secret_sha256", name="uq_api_tokens_secret_sha256"),
    )


def downgrade() -> None:
    op.drop_table("api_tokens")
