"""Alembic revisions, one module each, in order (Alembic itself skips this file)."""
