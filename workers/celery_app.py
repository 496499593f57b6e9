"""The Celery application of the distributed mode, built from settings (NOTES.md, "Celery and
Redis"; DESIGN.md principle 6).

``create_celery_app(config)`` returns an app with the two perception tasks of
``workers.tasks`` registered and configured so that a task is never lost and never needs to be
done only once:

- ``task_acks_late`` and ``task_reject_on_worker_lost``: a task is acknowledged after it ran;
  if its worker process dies (killed, out of memory) it goes back to the queue and another
  worker does it again. That is safe because the tasks are pure (``workers.tasks``).
- ``worker_prefetch_multiplier = 1``: a worker holds one task per process, so a dead worker
  strands one task, not a prefetched queue, and a slow one does not hoard work.
- soft and hard time limits, inside the Redis ``visibility_timeout`` (``backend.settings``
  checks the order): a task still running at the visibility timeout would be handed out twice.
  The hard limit kills the process, which with ``task_reject_on_worker_lost`` requeues the
  task; the soft limit, a little earlier, fails it cleanly instead, so a frame that always
  times out is not retried for ever.
- JSON only (``workers.payloads`` says how images travel), results in Redis, expiring after
  ``result_expires_s`` (the client forgets a result as soon as it has read it).
- unacknowledged tasks of a worker that died are looked for every tenth of the visibility
  timeout (at most every 10 s), not kombu's default of every 100 s.

No app exists at import time: ``forgetrace worker`` and ``forgetrace ingest`` each build one
from their settings. ``BrokerConfig`` is plain data so workers need not import the backend's
settings class; ``BrokerConfig.from_settings`` reads it from there.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from celery import Celery

from workers.tasks import CLASSIFY_TASK, POSE_TASK, WorkerModels, classify_views, pose_batch

if TYPE_CHECKING:
    from backend.settings import Settings

QUEUE = "forgetrace.perception"


@dataclass(frozen=True)
class BrokerConfig:
    broker_url: str
    result_url: str
    result_expires_s: int = 600
    soft_time_limit_s: float = 60.0
    time_limit_s: float = 90.0
    visibility_timeout_s: float = 300.0
    pose_model: Path = Path("models/pose.onnx")
    activity_model: Path = Path("models/activity.onnx")

    @classmethod
    def from_settings(cls, settings: Settings) -> BrokerConfig:
        if settings.broker_url is None:
            raise ValueError("no broker: set FORGETRACE_BROKER_URL or --broker redis://...")
        return cls(
            broker_url=settings.broker_url,
            result_url=settings.result_url or settings.broker_url,
            result_expires_s=settings.result_expires_s,
            soft_time_limit_s=settings.task_soft_time_limit_s,
            time_limit_s=settings.task_time_limit_s,
            visibility_timeout_s=settings.visibility_timeout_s,
            pose_model=settings.pose_model,
            activity_model=settings.activity_model,
        )

    @property
    def restore_interval_s(self) -> float:
        return max(1.0, min(10.0, self.visibility_timeout_s / 10))


def create_celery_app(config: BrokerConfig) -> Celery:
    """The app, with the perception tasks registered (module docstring)."""
    app = Celery("forgetrace", broker=config.broker_url, backend=config.result_url)
    transport: dict[str, Any] = {
        "visibility_timeout": config.visibility_timeout_s,
        "unacked_restore_interval": config.restore_interval_s,
        "unacked_restore_throttle": 1,
    }
    app.conf.update(
        task_serializer="json",
        result_serializer="json",
        accept_content=["json"],
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        worker_prefetch_multiplier=1,
        task_soft_time_limit=config.soft_time_limit_s,
        task_time_limit=config.time_limit_s,
        result_expires=config.result_expires_s,
        broker_transport_options=transport,
        result_backend_transport_options=transport,
        broker_connection_retry_on_startup=True,
        task_default_queue=QUEUE,
        task_create_missing_queues=True,
        worker_hijack_root_logger=False,
        enable_utc=True,
        timezone="UTC",
    )
    models = WorkerModels(config.pose_model, config.activity_model)

    @app.task(name=POSE_TASK)  # type: ignore[untyped-decorator]
    def pose_task(frames: list[str]) -> list[dict[str, Any]]:
        return pose_batch(models, frames)

    @app.task(name=CLASSIFY_TASK)  # type: ignore[untyped-decorator]
    def classify_task(clips: list[dict[str, Any]]) -> dict[str, Any]:
        return classify_views(models, clips)

    return app
