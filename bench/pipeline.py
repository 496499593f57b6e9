"""The whole pipeline's speed for three cameras: embedded, and with two Celery workers.

    .venv/bin/python -m bench.pipeline [RUN] [--pose-model models/pose.onnx]
                                       [--activity-model models/activity.onnx] [--repeats 3]

(run from the repository root). RUN is a generated twin run (``forgetrace sim generate``);
without it, 120 s of the ``demo`` scenario with seed 3 are generated into a temporary folder.
Each pass is ``forgetrace sim evaluate``'s replay (``backend.cli.sim_evaluate.evaluate_run``):
every instant of the run's three 1 FPS videos through decode, pose, tracking, localization,
proposals, clips and classification, as fast as the machine allows. Prints, as medians of
``--repeats`` passes:

- the real-time factor (shop seconds over wall seconds of the replay) embedded in one process,
  ONNX Runtime on one core (``forgetrace ingest``'s default ``--threads 1``) and on two, with
  each stage's share of the time;
- the same with pose and classification as Celery tasks on two ``forgetrace worker`` processes
  (``--concurrency 1``, one ONNX Runtime thread each) over a real ``redis-server`` on loopback:
  the cost of the round trips (the tasks carry lossless PNG frames). One site's pipeline waits
  for each instant's pose before the next, so a second worker adds capacity for more sites,
  not speed for one;
- the CPU seconds one camera frame costs (this process, and for the distributed mode the workers
  and redis-server too, read from ``/proc``), and from it how many 1 FPS cameras one 2-core
  machine keeps up with: ``cameras = 2 cores / CPU seconds per camera frame``, all of both cores
  busy and nothing else running. The wall-clock view is printed beside it:
  ``3 x real-time factor`` of the embedded pipeline on two cores, the cameras one ingest
  process keeps up with. Twin videos are 1 FPS, so decoding is 1 frame a second a camera; a
  real camera streaming 25 FPS costs more decoding than this measures.

Without ``--activity-model`` and no ``models/activity.onnx``, the shipped classifier's
architecture is exported untrained into the temporary folder (a note says so): its cost is the
real one, its decisions are not. The machines are shared: compare figures from one invocation.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from backend.cli.sim_evaluate import RunEvaluation, evaluate_run
from workers.activity import OnnxActivityClassifier
from workers.perception import pipeline_estimator
from workers.pipeline import ActivityClassifier
from workers.pose import PoseEstimator

DEFAULT_ACTIVITY = Path("models/activity.onnx")
WORKERS = 2
CORES = 2
FORGETRACE = [sys.executable, "-m", "backend.cli.main"]
STAGES = ("decode", "pose", "tracking", "localization", "proposal", "clips", "classification")
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


@dataclass(frozen=True)
class Pass:
    """One replay of the run: its real-time factor, CPU seconds and camera frames."""

    evaluation: RunEvaluation
    cpu_s: float
    camera_frames: int

    @property
    def realtime_factor(self) -> float:
        return self.evaluation.realtime_factor


def generated_run(folder: Path) -> Path:
    from sim.generate import generate
    from sim.scenario import load_scenario

    run = folder / "demo-3"
    print(f"generating {run} (120 s of the demo scenario, seed 3)", flush=True)
    generate(load_scenario("demo"), 3, 120.0, run, workers=1)
    return run


def untrained_classifier(folder: Path) -> Path:
    from training.activity_model import ActivityNet, ActivityNetConfig
    from training.activity_train import export_activity_onnx

    path = folder / "activity-untrained.onnx"
    print(
        f"note: no {DEFAULT_ACTIVITY}; timing the shipped classifier's architecture exported "
        f"untrained ({path}): its cost is real, its decisions are not",
        flush=True,
    )
    export_activity_onnx(ActivityNet(ActivityNetConfig()).eval(), path)
    return path


def tree_cpu_s(roots: list[int]) -> float:
    """CPU seconds (user + system) of the processes ``roots`` and all their descendants."""
    parents: dict[int, int] = {}
    ticks: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # gone meanwhile
        pid = int(entry.name)
        parents[pid], ticks[pid] = int(fields[1]), int(fields[11]) + int(fields[12])
    chosen, frontier = set(roots), list(roots)
    while frontier:
        parent = frontier.pop()
        children = [pid for pid, ppid in parents.items() if ppid == parent and pid not in chosen]
        chosen.update(children)
        frontier += children
    return sum(ticks.get(pid, 0) for pid in chosen) / CLOCK_TICKS


def replay(
    run: Path,
    estimator: PoseEstimator,
    classifier: ActivityClassifier,
    others: list[int] | None = None,
) -> Pass:
    """One pass; CPU seconds of this process plus the process trees of ``others``."""
    before = time.process_time() + tree_cpu_s(others or [])
    evaluation = evaluate_run(run, estimator=estimator, classifier=classifier)
    cpu_s = time.process_time() + tree_cpu_s(others or []) - before
    frames = evaluation.seconds.frames or evaluation.seconds.steps * 3
    return Pass(evaluation, cpu_s, frames)


def median_pass(passes: list[Pass]) -> Pass:
    return sorted(passes, key=lambda p: p.realtime_factor)[len(passes) // 2]


def cpu_per_frame_s(passes: list[Pass]) -> float:
    return statistics.median(p.cpu_s / p.camera_frames for p in passes)


def report(label: str, passes: list[Pass]) -> None:
    middle = median_pass(passes)
    seconds = middle.evaluation.seconds
    total = seconds.total or 1.0
    shares = ", ".join(f"{s} {100 * getattr(seconds, s) / total:.0f} %" for s in STAGES)
    per_frame = cpu_per_frame_s(passes)
    print(
        f"  {label}: real-time factor {middle.realtime_factor:5.1f}x "
        f"(median of {len(passes)}: {', '.join(f'{p.realtime_factor:.1f}' for p in passes)}); "
        f"{1000 * per_frame:.0f} CPU ms a camera frame",
        flush=True,
    )
    print(f"      wall time by stage: {shares}", flush=True)


@contextmanager
def redis_server(folder: Path) -> Iterator[tuple[str, subprocess.Popen[bytes]]]:
    """A throw-away redis-server on a free loopback port (as the tests run it)."""
    import socket

    import redis

    binary = shutil.which("redis-server")
    if binary is None:
        sys.exit(
            "bench/pipeline.py: redis-server is not installed (scripts/ensure-system-packages.sh)"
        )
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    command = [binary, "--port", str(port), "--bind", "127.0.0.1", "--dir", str(folder)]
    command += ["--save", "", "--appendonly", "no", "--maxmemory-policy", "noeviction"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"redis://127.0.0.1:{port}/0"
    try:
        client = redis.Redis.from_url(url)
        deadline = time.monotonic() + 10
        while True:
            try:
                client.ping()
                break
            except redis.ConnectionError:
                if process.poll() is not None or time.monotonic() > deadline:
                    sys.exit(f"bench/pipeline.py: redis-server did not start on port {port}")
                time.sleep(0.05)
        client.close()
        yield url, process
    finally:
        process.terminate()
        process.wait(10)


@contextmanager
def celery_workers(
    broker: str, pose_model: Path, activity_model: Path, folder: Path
) -> Iterator[list[subprocess.Popen[bytes]]]:
    """``WORKERS`` ``forgetrace worker --concurrency 1`` processes, ready."""
    env = dict(os.environ, FORGETRACE_BROKER_URL=broker)
    env["FORGETRACE_POSE_MODEL"], env["FORGETRACE_ACTIVITY_MODEL"] = (
        str(pose_model),
        str(activity_model),
    )
    processes, logs = [], []
    with ExitStack() as stack:
        for number in range(WORKERS):
            log = folder / f"worker-{number}.log"
            out = stack.enter_context(log.open("w"))
            command = [*FORGETRACE, "worker", "--concurrency", "1", "--name", f"bench{number}@%h"]
            processes.append(
                subprocess.Popen(command, env=env, stdout=out, stderr=subprocess.STDOUT)
            )
            logs.append(log)
        try:
            deadline = time.monotonic() + 120
            while not all(" ready." in log.read_text(errors="replace") for log in logs):
                if any(p.poll() is not None for p in processes) or time.monotonic() > deadline:
                    texts = "\n".join(log.read_text(errors="replace")[-1500:] for log in logs)
                    sys.exit(f"bench/pipeline.py: a worker did not start:\n{texts}")
                time.sleep(0.2)
            yield processes
        finally:
            for process in processes:
                process.terminate()
            for process in processes:
                try:
                    process.wait(30)
                except subprocess.TimeoutExpired:
                    process.kill()
                    process.wait()


def warm_up(estimator: PoseEstimator) -> None:
    """A few pose tasks at once, so that every worker has loaded its model before timing."""
    frame = np.zeros((480, 640, 3), dtype=np.uint8)
    calls = [
        threading.Thread(target=estimator.detect_batch, args=([frame] * 3,))
        for _ in range(2 * WORKERS)
    ]
    for call in calls:
        call.start()
    for call in calls:
        call.join()


def distributed_passes(
    run: Path, pose_model: Path, activity_model: Path, repeats: int, folder: Path
) -> list[Pass]:
    from workers.celery_app import BrokerConfig, create_celery_app
    from workers.remote import CeleryActivityClassifier, CeleryPoseEstimator

    with (
        redis_server(folder) as (broker, redis_process),
        celery_workers(broker, pose_model, activity_model, folder) as workers,
    ):
        config = BrokerConfig(
            broker_url=broker,
            result_url=broker,
            pose_model=pose_model,
            activity_model=activity_model,
        )
        app = create_celery_app(config)
        estimator, classifier = CeleryPoseEstimator(app, 60.0), CeleryActivityClassifier(app, 60.0)
        warm_up(estimator)
        others = [redis_process.pid, *(w.pid for w in workers)]
        return [replay(run, estimator, classifier, others) for _ in range(repeats)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", nargs="?", type=Path, help="a generated run (default: 120 s)")
    parser.add_argument("--pose-model", type=Path, default=Path("models/pose.onnx"))
    parser.add_argument("--activity-model", type=Path, help=f"default: {DEFAULT_ACTIVITY}")
    parser.add_argument("--repeats", type=int, default=3, help="passes per mode (median)")
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error("--repeats must be at least 1")
    with tempfile.TemporaryDirectory(prefix="bench-pipeline-") as temporary:
        folder = Path(temporary)
        run = args.run or generated_run(folder)
        activity_model = args.activity_model or (
            DEFAULT_ACTIVITY if DEFAULT_ACTIVITY.is_file() else untrained_classifier(folder)
        )
        pose_model = args.pose_model.resolve()
        activity_model = activity_model.resolve()
        load = ", ".join(f"{value:.1f}" for value in os.getloadavg())
        print(
            f"the pipeline over {run} (3 cameras at 1 FPS), pose {args.pose_model}, "
            f"classifier {activity_model.name}; load average {load} on {os.cpu_count()} cores:",
            flush=True,
        )
        embedded: dict[int, list[Pass]] = {}
        for threads in (1, 2):
            estimator = pipeline_estimator(pose_model, threads)
            classifier = OnnxActivityClassifier(activity_model, threads)
            embedded[threads] = [replay(run, estimator, classifier) for _ in range(args.repeats)]
            report(
                f"embedded, ONNX Runtime on {threads} core{'s' if threads > 1 else ''}",
                embedded[threads],
            )
        distributed = distributed_passes(run, pose_model, activity_model, args.repeats, folder)
        report(f"distributed, {WORKERS} workers x concurrency 1 over redis", distributed)

    print(f"1 FPS cameras one {CORES}-core machine keeps up with:", flush=True)
    for label, passes in (
        ("embedded, 1 core per process", embedded[1]),
        ("embedded, 2 cores", embedded[2]),
        (f"distributed, {WORKERS} workers", distributed),
    ):
        per_frame = cpu_per_frame_s(passes)
        print(
            f"  {label}: {CORES} / {per_frame:.3f} CPU s a camera frame = "
            f"{CORES / per_frame:.0f} cameras",
            flush=True,
        )
    wall = 3 * median_pass(embedded[2]).realtime_factor
    print(
        f"  one ingest process, embedded on 2 cores (wall clock): 3 x "
        f"{median_pass(embedded[2]).realtime_factor:.1f} = {wall:.0f} cameras",
        flush=True,
    )


if __name__ == "__main__":
    main()
