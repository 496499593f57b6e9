"""Runtime settings, from ``FORGETRACE_*`` environment variables (DESIGN.md principle 6).

Built by a factory, never at import time, so tests and the demo inject their own.

The distributed mode's settings (NOTES.md, "Celery and Redis") refuse what would lose or
duplicate work: a broker or result store that is not a Redis server (the server-less kombu
transports lose unacknowledged messages on a kill), and time limits that do not fit inside the
broker's visibility timeout (a task still running when the timeout passes is handed to a second
worker).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal
from urllib.parse import urlsplit

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

BROKER_SCHEMES = frozenset({"redis", "rediss"})
"""The brokers (and result stores) the distributed mode runs on."""


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="FORGETRACE_", extra="forbid")

    database_url: str = Field(
        default="sqlite:///var/forgetrace.db",
        description="Event store: sqlite:///PATH (embedded) or postgresql+psycopg://...",
    )
    site: Path | None = Field(default=None, description="Site file; the paper's shop if unset.")
    environment: Literal["development", "production"] = "development"
    web_app: Path | None = Field(
        default=None,
        description=(
            "The built web app (frontend/dist) that serve puts at /; unset: the one beside the "
            "source tree. An installed package (the Docker image) has none beside it."
        ),
    )
    snapshot_every: int = Field(default=1_000, ge=100, description="Facts between snapshots.")

    broker_url: str | None = Field(
        default=None,
        description="Celery broker, redis://HOST:PORT/DB; unset: perception runs in process.",
    )
    result_url: str | None = Field(
        default=None, description="Where task results wait (Redis); unset: the broker's server."
    )
    result_expires_s: int = Field(
        default=600, ge=10, description="Seconds an uncollected task result is kept in Redis."
    )
    task_soft_time_limit_s: float = Field(
        default=60.0, gt=0, description="A task running longer is interrupted (and fails)."
    )
    task_time_limit_s: float = Field(
        default=90.0, gt=0, description="A task running longer has its worker process killed."
    )
    visibility_timeout_s: float = Field(
        default=300.0,
        gt=0,
        description="Seconds before an unacknowledged task (its worker died) is redelivered.",
    )
    pose_model: Path = Field(
        default=Path("models/pose.onnx"), description="The pose model workers and ingest run."
    )
    activity_model: Path = Field(
        default=Path("models/activity.onnx"), description="The activity classifier they run."
    )
    backend_url: str = Field(
        default="http://127.0.0.1:8000", description="The API that ingest posts facts to."
    )
    ingest_token: str | None = Field(
        default=None, description="The ingest token (forgetrace users token create)."
    )
    session_idle_timeout_s: float = Field(
        default=30 * 60, gt=0, description="A browser session ends after this long unused."
    )
    session_absolute_timeout_s: float = Field(
        default=12 * 60 * 60, gt=0, description="A browser session ends this long after login."
    )

    @model_validator(mode="after")
    def _check_distributed(self) -> Settings:
        for name in ("broker_url", "result_url"):
            url = getattr(self, name)
            if url is not None and urlsplit(url).scheme.lower() not in BROKER_SCHEMES:
                raise ValueError(
                    f"{name} must be a Redis server (redis:// or rediss://), not "
                    f"{urlsplit(url).scheme or url!r}: server-less transports lose "
                    "unacknowledged tasks on a kill (NOTES.md, 'Celery and Redis')"
                )
        if not self.task_soft_time_limit_s < self.task_time_limit_s < self.visibility_timeout_s:
            raise ValueError(
                "need task_soft_time_limit_s < task_time_limit_s < visibility_timeout_s, got "
                f"{self.task_soft_time_limit_s} / {self.task_time_limit_s} / "
                f"{self.visibility_timeout_s}: a task still running at the visibility timeout "
                "would be handed to a second worker"
            )
        if self.session_idle_timeout_s > self.session_absolute_timeout_s:
            raise ValueError(
                f"session_idle_timeout_s ({self.session_idle_timeout_s}) must not exceed "
                f"session_absolute_timeout_s ({self.session_absolute_timeout_s})"
            )
        return self


def load_settings(**overrides: object) -> Settings:
    """The environment's settings; ``overrides`` (command-line options) win over it."""
    given = {key: value for key, value in overrides.items() if value is not None}
    return Settings(**given)  # type: ignore[arg-type]
