"""Perception speed: the pose model alone, and decode + pose + tracking + localization together.

    .venv/bin/python -m bench.perception [--run DIR] [--model models/pose.onnx] [--repeats 5]

(run from the repository root). Without ``--run`` it generates (once, cached in
``var/bench/perception-demo-1001``) ten minutes of the twin's ``demo`` scenario with seed 1001,
a day the shipped model never saw. Prints:

- pose inference frames per second at the model's input size, ONNX Runtime on one core
  (``intra_op_threads`` 1) and on two, frame by frame and in batches of three (one instant of
  the three cameras, as ``workers.perception.FrontEnd`` runs it); medians of ``--repeats`` runs
  over the same real frames;
- the real-time factor of the front end over the run's three cameras at 1 FPS (shop seconds
  over wall seconds of decoding, pose, tracking and localization; target at least 10), with
  the share of each stage; median of ``--repeats`` passes.

The machines are shared: compare figures from one invocation, not across days.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import cv2
import numpy as np

from sim.generate import generate
from sim.perception_eval import evaluate_perception
from sim.recording import read_run
from sim.scenario import load_scenario
from workers.perception import pipeline_estimator

CACHED_RUN = Path("var/bench/perception-demo-1001")


def default_run() -> Path:
    if not (CACHED_RUN / "run.json").is_file():
        print(f"generating {CACHED_RUN} (10 minutes of the demo scenario, seed 1001)")
        generate(load_scenario("demo"), 1001, 600.0, CACHED_RUN)
    return CACHED_RUN


def sample_frames(run: Path, count: int) -> list[np.ndarray]:
    """``count`` RGB frames spread over the run's cameras and time."""
    recording = read_run(run)
    per_camera = max(1, count // len(recording.cameras))
    frames = []
    for camera in recording.cameras:
        ok = [f.index for f in camera.frames if f.status == "ok"]
        wanted = set(ok[:: max(1, len(ok) // per_camera)][:per_camera])
        frames += [cv2.cvtColor(image, cv2.COLOR_BGR2RGB) for _, image in camera.images(wanted)]
    return frames


def pose_fps(
    model: Path, frames: list[np.ndarray], threads: int, batch: int, repeats: int
) -> float:
    estimator = pipeline_estimator(model, threads)
    rates = []
    for _ in range(repeats):
        began = time.perf_counter()
        for start in range(0, len(frames), batch):
            chunk = frames[start : start + batch]
            if batch == 1:
                estimator.detect(chunk[0])
            else:
                estimator.detect_batch(chunk)
        rates.append(len(frames) / (time.perf_counter() - began))
    return statistics.median(rates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, help="a generated run (default: a cached demo day)")
    parser.add_argument("--model", type=Path, default=Path("models/pose.onnx"))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--frames", type=int, default=30, help="frames for the pose timing")
    parser.add_argument("--steps", type=int, default=300, help="instants for the real-time factor")
    args = parser.parse_args()
    run = args.run or default_run()
    frames = sample_frames(run, args.frames)
    height, width = frames[0].shape[:2]
    print(f"pose model {args.model} on {len(frames)} frames of {run} ({width}x{height}):")
    for threads in (1, 2):
        for batch in (1, 3):
            fps = pose_fps(args.model, frames, threads, batch, args.repeats)
            print(
                f"  {threads} core{'s' if threads > 1 else ' '}, batch {batch}: "
                f"{fps:6.1f} frames/s  ({1000 / fps:5.1f} ms a frame)"
            )
    print(f"front end over {args.steps} instants of 3 cameras at 1 FPS (target >= 10x):")
    for threads in (1, 2):
        results = []
        for _ in range(max(1, min(3, args.repeats))):
            estimator = pipeline_estimator(args.model, threads)
            results.append(evaluate_perception(run, estimator, max_steps=args.steps))
        best = sorted(results, key=lambda r: r.realtime_factor)[len(results) // 2]
        total = best.pipeline_seconds
        shares = ", ".join(
            f"{name} {100 * seconds / total:.0f} %"
            for name, seconds in (
                ("decode", best.decode_seconds),
                ("pose", best.pose_seconds),
                ("tracking", best.tracking_seconds),
                ("localization", best.localization_seconds),
            )
        )
        print(
            f"  pose on {threads} core{'s' if threads > 1 else ' '}: real-time factor "
            f"{best.realtime_factor:5.1f}x (median of {len(results)}; {shares})"
        )


if __name__ == "__main__":
    main()
