"""Evidence: the keyframes of each recognised primitive, for the operator who checks it.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-18 00:00:00

One row per (event id, camera, kind): ``crop`` is the crane's crop the activity classifier saw,
``frame`` the camera's whole frame, each one JPEG with the time it shows. Rows are written once
and never changed (``backend.store.evidence``); they are evidence beside the log, not the log,
so a plant may prune old ones without touching the truth.
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "evidence",
        sa.Column("event_id", sa.String(64), primary_key=True),
        sa.Column("camera", sa.String(64), primary_key=True),
        sa.Column("kind", sa.String(8), primary_key=True),
        sa.Column("time_ms", sa.BigInteger(), nullable=False),
        sa.Column("jpeg", sa.LargeBinary(), nullable=False),
        sa.Column("stored_ms", sa.BigInteger(), nullable=False),
    )


def downgrade() -> None:
    op.drop_table("evidence")
