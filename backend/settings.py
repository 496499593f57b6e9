"""Runtime settings, from ``FORGETRACE_*`` environment variables (DESIGN.md principle 6).

Built by a factory, never at import time, so tests and the demo inject their own.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="FORGETRACE_", extra="forbid")

    database_url: str = Field(
        default="sqlite:///var/forgetrace.db",
        description="Event store: sqlite:///PATH (embedded) or postgresql+psycopg://...",
    )
    site: Path | None = Field(default=None, description="Site file; the paper's shop if unset.")
    environment: Literal["development", "production"] = "development"
    snapshot_every: int = Field(default=1_000, ge=100, description="Facts between snapshots.")


def load_settings() -> Settings:
    return Settings()
