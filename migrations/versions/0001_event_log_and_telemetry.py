"""The event log, its append-only triggers, and the crane telemetry table.

Revision ID: 0001
Revises:
Create Date: 2024-10-01 00:00:00

The log refuses every change to a stored event (DESIGN.md principle 1), in the database itself
so that no code path (a bug, a hand-typed SQL statement) can rewrite history:

- SQLite: BEFORE UPDATE and BEFORE DELETE triggers that RAISE(ABORT). SQLite's REPLACE conflict
  resolution deletes the conflicting row without firing DELETE triggers (unless the connection
  enabled recursive_triggers), so a BEFORE INSERT trigger also refuses a row whose position or
  event id is taken: ``INSERT OR REPLACE`` cannot overwrite an event.
- PostgreSQL: one plpgsql function raising an exception, fired by a row-level BEFORE UPDATE OR
  DELETE trigger and a statement-level BEFORE TRUNCATE trigger (TRUNCATE fires no DELETE
  triggers). ``INSERT ... ON CONFLICT DO UPDATE`` runs into the UPDATE trigger.

Triggers do not stop the table's owner from dropping the table or disabling them: in
production, run the application under a role that does not own the tables.

``crane_positions`` is telemetry, pruned and downsampled after a retention period, and so
deliberately has no such triggers.
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0001"
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

APPEND_ONLY = "forgetrace: the event log is append-only"

_SQLITE_TRIGGERS = {
    "events_refuse_update": f"""
        CREATE TRIGGER events_refuse_update BEFORE UPDATE ON events
        BEGIN SELECT RAISE(ABORT, '{APPEND_ONLY} (UPDATE refused)'); END
    """,
    "events_refuse_delete": f"""
        CREATE TRIGGER events_refuse_delete BEFORE DELETE ON events
        BEGIN SELECT RAISE(ABORT, '{APPEND_ONLY} (DELETE refused)'); END
    """,
    "events_refuse_replace": f"""
        CREATE TRIGGER events_refuse_replace BEFORE INSERT ON events
        WHEN EXISTS (
            SELECT 1 FROM events WHERE position = NEW.position OR event_id = NEW.event_id
        )
        BEGIN SELECT RAISE(ABORT, '{APPEND_ONLY} (position or event id taken)'); END
    """,
}

_POSTGRES_FUNCTION = f"""
    CREATE FUNCTION forgetrace_refuse_change() RETURNS trigger LANGUAGE plpgsql AS $$
    BEGIN
        RAISE EXCEPTION '{APPEND_ONLY} (% refused on %)', TG_OP, TG_TABLE_NAME
            USING ERRCODE = 'restrict_violation';
    END
    $$
"""
_POSTGRES_TRIGGERS = {
    "events_refuse_change": """
        CREATE TRIGGER events_refuse_change BEFORE UPDATE OR DELETE ON events
        FOR EACH ROW EXECUTE FUNCTION forgetrace_refuse_change()
    """,
    "events_refuse_truncate": """
        CREATE TRIGGER events_refuse_truncate BEFORE TRUNCATE ON events
        FOR EACH STATEMENT EXECUTE FUNCTION forgetrace_refuse_change()
    """,
}

_POSITION = sa.BigInteger().with_variant(sa.Integer(), "sqlite")


def upgrade() -> None:
    op.create_table(
        "events",
        sa.Column("position", _POSITION, primary_key=True, autoincrement=False),
        sa.Column("event_id", sa.String(64), nullable=False),
        sa.Column("type", sa.String(32), nullable=False),
        sa.Column("time_ms", sa.BigInteger(), nullable=False),
        sa.Column("recorded_ms", sa.BigInteger(), nullable=False),
        sa.Column("data", sa.Text(), nullable=False),
        sa.UniqueConstraint("event_id", name="uq_events_event_id"),
        sa.CheckConstraint("position > 0", name="ck_events_position_positive"),
    )
    op.create_index("ix_events_time_ms", "events", ["time_ms", "position"])
    op.create_table(
        "crane_positions",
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
    dialect = op.get_context().dialect.name
    if dialect == "sqlite":
        for ddl in _SQLITE_TRIGGERS.values():
            op.execute(ddl)
    elif dialect == "postgresql":
        op.execute(_POSTGRES_FUNCTION)
        for ddl in _POSTGRES_TRIGGERS.values():
            op.execute(ddl)
    else:
        raise NotImplementedError(f"no append-only triggers for the {dialect} dialect")


def downgrade() -> None:
    dialect = op.get_context().dialect.name
    if dialect == "sqlite":
        for name in _SQLITE_TRIGGERS:
            op.execute(f"DROP TRIGGER IF EXISTS {name}")
    elif dialect == "postgresql":
        for name in _POSTGRES_TRIGGERS:
            op.execute(f"DROP TRIGGER IF EXISTS {name} ON events")
        op.execute("DROP FUNCTION IF EXISTS forgetrace_refuse_change()")
    op.drop_table("crane_positions")
    op.drop_index("ix_events_time_ms", table_name="events")
    op.drop_table("events")
