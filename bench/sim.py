"""Twin generation speed: a whole ``forgetrace sim generate`` run, stage by stage.

    .venv/bin/python bench/sim.py [--scenario paper] [--duration 2h] [--runs 1] [--seed 1]
                                  [--workers 1,2] [--keep DIR]

Generates the scenario (default: the paper's, 2 hours, its three cameras at 1 FPS, 640x480,
every realism effect and fault of the scenario on) into a temporary folder ``--runs`` times for
each ``--workers`` setting (render processes; default: one per core) and prints, as medians
over the runs, the wall seconds of each stage (simulate, render + encode, assemble, truth,
calibrate), the total, the milliseconds per camera frame and the real-time factor. The issue's
budget: a 2-hour, 3-camera paper run in under 5 minutes on the 2-core machine; a shorter
``--duration`` is judged against the same budget scaled to its length. The load average is
printed too, and the CPU seconds the run used (this process, its render workers and their
ffmpeg encoders): other work on the machine slows the wall figures down, and CPU seconds over
the number of cores is what the run would take on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import tempfile
from pathlib import Path

# Run as a script, this file's folder comes first on sys.path, where ``import sim`` would find
# this very file (bench/sim.py) instead of the twin's package.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

from backend.cli.sim import parse_duration  # noqa: E402
from sim.generate import GenerateReport, generate  # noqa: E402
from sim.scenario import load_scenario  # noqa: E402

BUDGET_S = 300.0
BUDGET_FOR_S = 7200.0
STAGES = ("simulate", "render", "assemble", "truth", "calibrate")


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--scenario", default="paper", help="built-in name or YAML file")
    parser.add_argument("--duration", default="2h", help="2h, 90m, 45s or seconds")
    parser.add_argument("--runs", type=int, default=1, help="runs per setting (median)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--workers", default="", help="comma-separated render process counts (default: cores)"
    )
    parser.add_argument("--keep", type=Path, help="write the (last) run here instead of a temp dir")
    args = parser.parse_args()
    scenario = load_scenario(args.scenario)
    duration_s = parse_duration(args.duration)
    settings: list[int | None] = [int(w) for w in args.workers.split(",") if w.strip()] or [None]
    cameras = len(scenario.camera_layout.cameras)
    print(
        f"scenario {scenario.name!r}, {duration_s / 3600:g} h, {cameras} cameras, seed "
        f"{args.seed}, {args.runs} run(s) per setting, {os.cpu_count()} CPUs, load average "
        f"{' '.join(f'{v:.2f}' for v in os.getloadavg())}"
    )
    budget = BUDGET_S * duration_s / BUDGET_FOR_S
    for workers in settings:
        reports: list[GenerateReport] = []
        cpu: list[float] = []
        for _ in range(args.runs):
            before = cpu_seconds()
            with tempfile.TemporaryDirectory(prefix="bench-sim-") as folder:
                out = args.keep if args.keep is not None else Path(folder)
                reports.append(generate(scenario, args.seed, duration_s, out, workers=workers))
            cpu.append(cpu_seconds() - before)
        print_setting(reports, statistics.median(cpu), budget)
    print(f"load average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


def cpu_seconds() -> float:
    """User + system CPU of this process and of its finished children (workers, ffmpeg)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def print_setting(reports: list[GenerateReport], cpu_s: float, budget_s: float) -> None:
    first = reports[0]
    wall = statistics.median(r.wall_s for r in reports)
    print(f"\nworkers {first.workers}: {first.frames} frames ({len(first.cameras)} cameras)")
    for stage in STAGES:
        seconds = statistics.median(r.stages_s.get(stage, 0.0) for r in reports)
        print(f"  {stage:10s} {seconds:8.2f} s")
    print(f"  {'total':10s} {wall:8.2f} s  ({wall / first.frames * 1e3:.2f} ms per camera frame)")
    print(f"  real-time factor {first.duration_s / wall:.1f}x")
    cores = os.cpu_count() or 1
    print(
        f"  CPU {cpu_s:.1f} s ({cpu_s / first.frames * 1e3:.2f} ms per camera frame); on "
        f"{cores} idle cores at best {cpu_s / cores:.1f} s"
    )
    for warning in first.warnings:
        print(f"  warning: {warning}")
    verdict = "met" if wall < budget_s else "MISSED"
    print(f"  budget {budget_s:.0f} s (5 minutes per 2-hour run): {verdict}")


if __name__ == "__main__":
    main()
