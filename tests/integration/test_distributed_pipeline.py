"""The distributed mode with real components: redis-server, `forgetrace worker` processes, Celery.

The pipeline over a short twin run (``tests.support.twin_fixtures``: 90 s, three proposals)
once embedded and once with pose and classification as Celery tasks must give the same facts
(same ids, same content) and the same telemetry: the tasks carry lossless images and exact
floats, so perception is the same computation wherever it runs.

In the distributed run the worker is killed (SIGKILL, the whole process group) in the middle
of a task, a second worker is started, and the run goes on: the task the first worker had
taken and not acknowledged comes back after the broker's visibility timeout (8 s here), the
second worker does it again, and the facts and telemetry are still exactly the embedded ones,
nothing missing and nothing twice. The errors a client sees without workers or without a broker
name the problem, and the settings refuse a broker that would lose tasks.
"""

from __future__ import annotations

import functools
import os
import re
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from backend.settings import Settings
from tests.support.live_backend import wait_until
from tests.support.redis_server import free_port, redis_server
from tests.support.twin_fixtures import (
    fact_rows,
    position_rows,
    replay_pipeline,
)
from workers.activity import OnnxActivityClassifier
from workers.celery_app import BrokerConfig, create_celery_app
from workers.perception import pipeline_estimator
from workers.remote import (
    BrokerUnreachable,
    CeleryActivityClassifier,
    CeleryPoseEstimator,
    RemoteTaskTimeout,
)
from workers.sinks import CollectingSink

ROOT = Path(__file__).resolve().parents[2]
POSE_MODEL = ROOT / "models" / "pose.onnx"
FORGETRACE = [sys.executable, "-m", "backend.cli.main"]
LIMITS = {
    "FORGETRACE_TASK_SOFT_TIME_LIMIT_S": "5",
    "FORGETRACE_TASK_TIME_LIMIT_S": "6",
    "FORGETRACE_VISIBILITY_TIMEOUT_S": "8",
}
"""Short, so a dead worker's task comes back within the test (production: 60 / 90 / 300 s)."""
KILL_AFTER_TASKS = 40
RECEIVED = re.compile(r"Task forgetrace\.(\w+)\[([0-9a-f-]+)\] received")
FINISHED = re.compile(r"Task forgetrace\.(\w+)\[([0-9a-f-]+)\] finished")


@pytest.fixture(scope="module")
def run(short_demo_run: Path) -> Path:
    return short_demo_run


@pytest.fixture(scope="module")
def activity_model(grasping_model: Path) -> Path:
    return grasping_model


@pytest.fixture(scope="module")
def broker(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    with redis_server(tmp_path_factory.mktemp("redis")) as url:
        yield url


def config(broker: str, activity_model: Path) -> BrokerConfig:
    return BrokerConfig(
        broker_url=broker,
        result_url=broker,
        soft_time_limit_s=5.0,
        time_limit_s=6.0,
        visibility_timeout_s=8.0,
        pose_model=POSE_MODEL,
        activity_model=activity_model,
    )


class WorkerProcess:
    """`forgetrace worker` as a child process in a session of its own (so that SIGKILL to its
    group takes its pool processes with it), logging to a file the test reads."""

    def __init__(self, name: str, broker: str, activity_model: Path, log: Path) -> None:
        env = dict(os.environ, FORGETRACE_BROKER_URL=broker, **LIMITS)
        env["FORGETRACE_POSE_MODEL"] = str(POSE_MODEL)
        env["FORGETRACE_ACTIVITY_MODEL"] = str(activity_model)
        self.log = log
        self._out = log.open("w")
        self.process = subprocess.Popen(
            [*FORGETRACE, "worker", "--concurrency", "1", "--name", f"{name}@test"],
            cwd=ROOT,
            env=env,
            stdout=self._out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        wait_until(self._ready, f"worker {name} ready (log {log})", deadline_s=60)

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def received(self) -> list[str]:
        """Ids of the tasks this worker took, in order."""
        return [match[2] for match in RECEIVED.finditer(self.text())]

    def finished(self) -> set[str]:
        """Ids of the tasks this worker finished (logged before it acknowledges them)."""
        return {match[2] for match in FINISHED.finditer(self.text())}

    def _ready(self) -> bool:
        if self.process.poll() is not None:
            raise AssertionError(f"the worker exited {self.process.returncode}:\n{self.text()}")
        return " ready." in self.text()

    def freeze(self) -> None:
        os.killpg(self.process.pid, signal.SIGSTOP)

    def thaw(self) -> None:
        os.killpg(self.process.pid, signal.SIGCONT)

    def kill(self) -> None:
        os.killpg(self.process.pid, signal.SIGKILL)
        self.process.wait(timeout=10)
        self._out.close()

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait(timeout=10)
        self._out.close()


@pytest.fixture(scope="module")
def embedded(run: Path, activity_model: Path) -> CollectingSink:
    return replay_pipeline(
        run, pipeline_estimator(POSE_MODEL), OnnxActivityClassifier(activity_model)
    )


def test_a_worker_killed_mid_task_changes_nothing_the_pipeline_produces(
    run: Path,
    activity_model: Path,
    broker: str,
    embedded: CollectingSink,
    tmp_path: Path,
) -> None:
    first = WorkerProcess("first", broker, activity_model, tmp_path / "first.log")
    workers = [first]
    killed: list[str] = []

    app = create_celery_app(config(broker, activity_model))

    def kill_mid_task() -> None:
        """After KILL_AFTER_TASKS tasks, kill the first worker while a task is in its hands.

        The worker is frozen first, so its last task cannot finish between looking and
        killing; a task the worker has not logged as finished is not acknowledged yet (with
        late acknowledgement the pool process logs it, then the worker acks). A task
        that had already finished when the worker froze is let go, and the next one is tried.
        (The task's result cannot tell: the client forgets each result once it has it.)"""

        def took_more(than: int) -> bool:
            return len(first.received()) > than

        taken = KILL_AFTER_TASKS
        while True:
            wait_until(functools.partial(took_more, taken), "tasks done", 120)
            first.freeze()
            taken = len(first.received())
            last = first.received()[-1]
            if last not in first.finished():
                break
            first.thaw()
        killed.append(last)
        first.kill()
        workers.append(WorkerProcess("second", broker, activity_model, tmp_path / "second.log"))

    killer = threading.Thread(target=kill_mid_task, daemon=True)
    killer.start()
    try:
        distributed = replay_pipeline(
            run, CeleryPoseEstimator(app, timeout_s=60), CeleryActivityClassifier(app, 60)
        )
        killer.join(timeout=60)
    finally:
        for worker in workers:
            worker.stop()
        app.close()

    assert killed, "the first worker was never killed"
    second = workers[1]
    assert killed[0] in second.received(), "the killed worker's task was not redelivered"
    assert second.received().count(killed[0]) == 1
    assert fact_rows(f for f, _ in embedded.facts), "the embedded run produced no facts"
    assert fact_rows(f for f, _ in distributed.facts) == fact_rows(f for f, _ in embedded.facts)
    assert position_rows(distributed.telemetry) == position_rows(embedded.telemetry)
    ids = [f.event_id for f, _ in distributed.facts]
    assert len(ids) == len(set(ids))


def test_a_pose_task_answers_what_the_model_answers_in_process(
    run: Path, activity_model: Path, broker: str, tmp_path: Path
) -> None:
    import cv2

    capture = cv2.VideoCapture(str(run / "cameras" / "c1.mp4"))
    frames = []
    for _ in range(3):
        ok, image = capture.read()
        assert ok
        frames.append(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
    capture.release()
    worker = WorkerProcess("pose", broker, activity_model, tmp_path / "pose.log")
    app = create_celery_app(config(broker, activity_model))
    try:
        remote = CeleryPoseEstimator(app, timeout_s=30).detect_batch(frames)
    finally:
        worker.stop()
        app.close()
    local = pipeline_estimator(POSE_MODEL).detect_batch(frames)
    assert [len(d) for d in remote] == [len(d) for d in local]
    for got, expected in zip(remote, local, strict=True):
        assert np.array_equal(got.class_ids, expected.class_ids)
        assert np.array_equal(got.boxes_xyxy, expected.boxes_xyxy)
        assert np.array_equal(got.scores, expected.scores)
        assert np.array_equal(got.keypoints, expected.keypoints)


def test_without_a_worker_the_client_says_so_within_its_timeout(
    broker: str, activity_model: Path
) -> None:
    app = create_celery_app(config(broker, activity_model))
    frame = np.zeros((48, 64, 3), dtype=np.uint8)
    try:
        with pytest.raises(RemoteTaskTimeout, match=r"no result within 0\.5 s.*forgetrace worker"):
            CeleryPoseEstimator(app, timeout_s=0.5).detect_batch([frame])
    finally:
        app.control.purge()
        app.close()


def test_without_a_broker_the_client_names_it(activity_model: Path) -> None:
    url = f"redis://127.0.0.1:{free_port()}/0"
    app = create_celery_app(config(url, activity_model))
    clip = np.zeros((1, 8, 8, 3), dtype=np.uint8)
    try:
        with pytest.raises(BrokerUnreachable, match="cannot reach the broker at redis://127"):
            CeleryActivityClassifier(app, timeout_s=5).classify([clip])
    finally:
        app.close()


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"broker_url": "filesystem://"}, "must be a Redis server"),
        ({"broker_url": "sqla+sqlite:///x.db"}, "must be a Redis server"),
        ({"result_url": "rpc://"}, "must be a Redis server"),
        ({"task_time_limit_s": 400.0}, "visibility_timeout_s"),
        ({"task_soft_time_limit_s": 95.0}, "task_soft_time_limit_s < task_time_limit_s"),
    ],
)
def test_settings_refuse_a_broker_or_limits_that_lose_or_double_tasks(
    changes: dict[str, object], message: str
) -> None:
    with pytest.raises(ValidationError, match=re.escape(message)):
        Settings(**changes)  # type: ignore[arg-type]
