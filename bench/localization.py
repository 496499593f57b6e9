"""Tracking and floor localization: how fast, and how accurate on the twin over several seeds.

    .venv/bin/python -m bench.localization [--seeds 1,2,3,5,7,11,23] [--duration 1500]

(run from the repository root, as a module: it reuses the twin harness of the integration test)

Prints SORT's speed (frames and track updates per second, one core, pure Python + NumPy; the
SORT paper reports 260 Hz for its reference), the localizer's steps per second per floor model,
and the issue 4 accuracy table of ``tests/integration/test_localization_on_twin.py`` per seed.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from tests.integration.test_localization_on_twin import format_table, run_twin
from workers.detections import CRANE, Detections
from workers.tracking import SortTracker


def tracker_speed(objects: int, frames: int = 2000) -> tuple[float, float]:
    """(frames per second, track updates per second) for ``objects`` boxes moving steadily."""
    rng = np.random.default_rng(0)
    start = rng.uniform(0, 500, (objects, 2))
    velocity = rng.uniform(-5, 5, (objects, 2))
    sequence = []
    for k in range(frames):
        centre = start + k * velocity
        boxes = np.column_stack([centre - 20, centre + 20])
        sequence.append(
            Detections(
                np.full(objects, CRANE, dtype=np.int64),
                boxes,
                np.ones(objects),
                np.ones((objects, 3, 3)),
            )
        )
    tracker = SortTracker()
    began = time.perf_counter()
    for detections in sequence:
        tracker.update(detections)
    elapsed = time.perf_counter() - began
    return frames / elapsed, frames * objects / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="1,2,3,5,7,11,23")
    parser.add_argument("--duration", type=float, default=1500.0)
    args = parser.parse_args()
    print("SORT, one camera:")
    for objects in (2, 7, 20):
        fps, updates = tracker_speed(objects)
        print(f"  {objects:>2} objects: {fps:8.0f} frames/s  {updates:9.0f} track updates/s")
    for seed in (int(s) for s in args.seeds.split(",")):
        began = time.perf_counter()
        run = run_twin(seed=seed, duration_s=args.duration)
        elapsed = time.perf_counter() - began
        print()
        print(format_table(run))
        print(
            f"  (whole run: simulate, annotate, track 3 cameras, localize twice: {elapsed:.1f} s)"
        )


if __name__ == "__main__":
    main()
