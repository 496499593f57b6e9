"""The ingest process's side of the distributed mode: pose and classification as Celery tasks.

``CeleryPoseEstimator`` is a ``workers.pose.PoseEstimator`` and ``CeleryActivityClassifier`` a
``workers.pipeline.ActivityClassifier``: ``FrontEnd`` and ``SitePipeline`` run unchanged over
them, and what they return is what the in-process models return, bit for bit
(``workers.payloads``). Each call sends one task and waits for its result up to ``timeout_s``;
the default leaves room for a redelivery (the worker that took the task dies, the task comes
back after the broker's visibility timeout and another worker does it).

Errors (Celery's and kombu's are translated here, ``raise ... from``)::

    RemoteTaskError
    ├── BrokerUnreachable     the broker or result store cannot be reached (checked with a
    │                         ping before the first task: ``check_broker``)
    ├── RemoteTaskTimeout     no result within timeout_s (no worker running, or all too busy)
    └── RemoteTaskFailed      the worker raised (a bad model, a malformed payload); its message
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import redis
from celery import Celery
from celery.exceptions import TimeoutError as CeleryTimeoutError
from kombu.exceptions import OperationalError
from numpy.typing import ArrayLike, NDArray

from workers.activity import ActivityDecision
from workers.detections import Detections
from workers.payloads import (
    PayloadError,
    decision_from_json,
    detections_from_json,
    encode_clip,
    encode_frames,
)
from workers.sources import redact_url
from workers.tasks import CLASSIFY_TASK, POSE_TASK

DEFAULT_TIMEOUT_S = 600.0
"""Above the default visibility timeout plus hard time limit (300 + 90 s): a task whose worker
died is redone before the ingest process gives up on it."""


class RemoteTaskError(RuntimeError):
    """A perception task that gave no usable answer; the message says which and why."""


class BrokerUnreachable(RemoteTaskError):
    """The task could not be sent to the broker."""


class RemoteTaskTimeout(RemoteTaskError):
    """No result came back in time."""


class RemoteTaskFailed(RemoteTaskError):
    """The worker raised while running the task."""


def check_broker(app: Celery, timeout_s: float = 5.0) -> None:
    """Ping the broker and the result store; ``BrokerUnreachable`` naming the one that fails.

    Celery itself retries a result store it cannot reach for 20 s before it gives up with a
    bare RuntimeError; asking first turns a wrong URL or a stopped Redis into a clear error.
    """
    for role, url in (("broker", app.conf.broker_url), ("result store", app.conf.result_backend)):
        client = redis.Redis.from_url(
            str(url), socket_connect_timeout=timeout_s, socket_timeout=timeout_s
        )
        try:
            client.ping()
        except redis.RedisError as exc:
            raise BrokerUnreachable(
                f"cannot reach the {role} at {redact_url(str(url))}: {exc}"
            ) from exc
        finally:
            client.close()


class _TaskCaller:
    def __init__(self, app: Celery, timeout_s: float) -> None:
        if timeout_s <= 0:
            raise ValueError(f"timeout_s must be positive, got {timeout_s}")
        self.app, self.timeout_s = app, timeout_s
        self._checked = False

    def call(self, name: str, argument: Any, what: str) -> Any:
        broker = redact_url(str(self.app.conf.broker_url))
        if not self._checked:
            try:
                check_broker(self.app)
            except BrokerUnreachable as exc:
                raise BrokerUnreachable(f"{what}: {exc}") from exc
            self._checked = True
        try:
            result = self.app.send_task(name, args=(argument,))
        except (OperationalError, RuntimeError) as exc:  # RuntimeError: the result store
            raise BrokerUnreachable(f"{what}: cannot reach the broker at {broker}: {exc}") from exc
        try:
            return result.get(timeout=self.timeout_s, propagate=True, disable_sync_subtasks=False)
        except CeleryTimeoutError as exc:
            raise RemoteTaskTimeout(
                f"{what}: no result within {self.timeout_s:g} s from the workers on {broker} "
                "(is `forgetrace worker` running there?)"
            ) from exc
        except (OperationalError, RuntimeError) as exc:
            raise BrokerUnreachable(f"{what}: lost the broker at {broker}: {exc}") from exc
        except Exception as exc:  # the worker's own exception, re-raised by Celery
            failure = f"{type(exc).__name__}: {exc}"
            raise RemoteTaskFailed(f"{what}: the worker failed: {failure}") from exc
        finally:
            result.forget()


class CeleryPoseEstimator:
    """The pose model of the workers (``workers.pose.PoseEstimator``); one task per batch."""

    def __init__(self, app: Celery, timeout_s: float = DEFAULT_TIMEOUT_S) -> None:
        self._caller = _TaskCaller(app, timeout_s)

    def detect(self, image: ArrayLike) -> Detections:
        return self.detect_batch([image])[0]

    def detect_batch(self, images: Sequence[ArrayLike]) -> list[Detections]:
        if not images:
            return []
        frames = encode_frames([np.asarray(image, dtype=np.uint8) for image in images])
        answer = self._caller.call(POSE_TASK, frames, f"pose on {len(frames)} frame(s)")
        if not isinstance(answer, list) or len(answer) != len(frames):
            raise RemoteTaskFailed(f"pose on {len(frames)} frame(s): answered {answer!r:.80}")
        try:
            return [detections_from_json(item) for item in answer]
        except PayloadError as exc:
            raise RemoteTaskFailed(f"pose: a malformed answer: {exc}") from exc


class CeleryActivityClassifier:
    """The activity classifier of the workers (``workers.pipeline.ActivityClassifier``)."""

    def __init__(self, app: Celery, timeout_s: float = DEFAULT_TIMEOUT_S) -> None:
        self._caller = _TaskCaller(app, timeout_s)

    def classify(self, views: Sequence[NDArray[np.uint8]]) -> ActivityDecision:
        if not views:
            raise ValueError("a proposal needs at least one view clip to classify")
        clips = [encode_clip(np.asarray(clip)) for clip in views]
        answer = self._caller.call(CLASSIFY_TASK, clips, f"classification of {len(clips)} view(s)")
        try:
            return decision_from_json(answer)
        except PayloadError as exc:
            raise RemoteTaskFailed(f"classification: a malformed answer: {exc}") from exc
