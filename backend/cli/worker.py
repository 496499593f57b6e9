"""``forgetrace worker [--concurrency N] [--broker URL]``: a Celery worker for perception tasks.

The heavy, stateless half of the pipeline (DESIGN.md, "The data flow"): pose on the frames of
one instant and classification of a proposal's view clips, taken from the Redis broker that
``forgetrace ingest --broker URL`` sends them to. Run as many as the cameras need, on as many
machines; each runs ``--concurrency`` processes (default: one per core), each with its own
copy of the models (``workers.tasks``). Settings come from ``FORGETRACE_*`` (``backend.settings``:
broker, result store, time limits, visibility timeout, model paths); options override them.

The models are checked before the worker starts taking tasks, so a missing or unusable file is
an error at once (exit 2) rather than a failure of every task. SIGTERM is Celery's warm
shutdown: the tasks running are finished and acknowledged, the rest stay in the queue.
"""

from __future__ import annotations

import argparse
import logging
import os
import socket
from pathlib import Path
from typing import Any

from backend.cli.common import fail, positive_int


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "worker",
        help="run a Celery worker for pose and activity classification tasks",
        description="Take perception tasks (pose on frames, classification of clips) from the "
        "Redis broker the settings or --broker name.",
    )
    parser.add_argument(
        "--concurrency", type=positive_int, default=None, help="worker processes (default: cores)"
    )
    parser.add_argument("--broker", help="redis://HOST:PORT/DB (default: $FORGETRACE_BROKER_URL)")
    parser.add_argument("--pose-model", type=Path, help="default: $FORGETRACE_POSE_MODEL")
    parser.add_argument("--activity-model", type=Path, help="default: $FORGETRACE_ACTIVITY_MODEL")
    parser.add_argument("--name", help="this worker's node name (default: forgetrace-PID@HOST)")
    parser.add_argument("--loglevel", default="INFO", choices=("DEBUG", "INFO", "WARNING"))
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from celery.signals import task_postrun
    from pydantic import ValidationError

    from backend.settings import load_settings
    from workers.activity import ActivityModelError, OnnxActivityClassifier
    from workers.celery_app import QUEUE, BrokerConfig, create_celery_app
    from workers.perception import pipeline_estimator
    from workers.pose import PoseModelError

    logging.basicConfig(
        level=args.loglevel, format="%(asctime)s %(levelname)s %(processName)s %(message)s"
    )
    try:
        settings = load_settings(
            broker_url=args.broker, pose_model=args.pose_model, activity_model=args.activity_model
        )
        config = BrokerConfig.from_settings(settings)
    except (ValidationError, ValueError) as exc:
        return fail(f"worker: {exc}")
    try:  # checked here, loaded again in each process (sessions do not survive a fork)
        pipeline_estimator(config.pose_model)
        OnnxActivityClassifier(config.activity_model)
    except (PoseModelError, ActivityModelError) as exc:
        return fail(f"worker: {exc}")
    if args.loglevel != "DEBUG":  # a line per task with its whole result is for debugging
        logging.getLogger("celery.app.trace").setLevel(logging.WARNING)
        task_postrun.connect(_log_finished, weak=False)
    app = create_celery_app(config)
    worker = app.Worker(
        hostname=args.name or f"forgetrace-{os.getpid()}@{socket.gethostname()}",
        concurrency=args.concurrency,
        pool="prefork",
        loglevel=args.loglevel,
        queues=[QUEUE],
        without_gossip=True,
        without_mingle=True,
        without_heartbeat=True,
        optimization="fair",
    )
    worker.start()
    code: int = worker.exitcode or 0
    return code


def _log_finished(task_id: str, task: Any, state: str | None = None, **_: Any) -> None:
    """One short line per finished task instead of Celery's line with the whole result.

    It is written by the pool process before the worker acknowledges the task, so a task
    without this line has not been acknowledged."""
    logging.getLogger("forgetrace.worker").info(
        "Task %s[%s] finished: %s", task.name, task_id, state
    )
