"""How the twin's shop operations compare with the paper, over many seeds.

    .venv/bin/python bench/operations.py [--seeds 30] [--hours 8] [--scenario paper]

For each seed it simulates one shift and prints the spread (min, median, max over seeds) of:
workpieces dispatched of those that arrived, grasps per workpiece (Table 9: 5-10), the share of
stationary intervals that are neither grasp nor release (about a third), mean stationary
durations by label (Table 4: grasp 59 s, release 42 s, none 38 s, from stop to start), and how
many times crane-1's work crane-2's is (Table 8: about nine). Parked intervals (a crane with
no job) are left out of the interval figures, as the paper's table counts handling stops.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

# Run as a script from the repository root: make `sim` the twin package, not this folder's file.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).parent.resolve()]

from sim.operations import simulate  # noqa: E402
from sim.scenario import load_scenario, site_for  # noqa: E402


def shift_figures(scenario_name: str, seed: int, hours: float) -> dict[str, float]:
    scenario = load_scenario(scenario_name)
    simulation = simulate(scenario, site_for(scenario), seed=seed, duration_s=hours * 3600)
    events = simulation.truth.events
    arrived = {e.workpiece for e in events if e.type == "Incoming"}
    dispatched = {e.workpiece for e in events if e.type == "Outgoing"}
    grasps = Counter(e.workpiece for e in events if e.type == "Grasp")
    by_crane = Counter(e.crane for e in events if e.type == "Grasp")
    intervals = [i for i in simulation.truth.intervals if i.closed and i.cause != "parked"]
    labels = Counter(i.label for i in intervals)
    figures = {
        "dispatched share": len(dispatched & arrived) / max(1, len(arrived)),
        "grasps per workpiece": statistics.mean(grasps[w] for w in arrived) if arrived else 0.0,
        "none share of intervals": labels["none"] / max(1, len(intervals)),
        "crane-1 / crane-2 work": by_crane["crane-1"] / max(1, by_crane["crane-2"]),
    }
    for label in ("grasp", "release", "none"):
        durations = [i.duration_s for i in intervals if i.label == label]
        figures[f"mean {label} interval s"] = statistics.mean(durations) if durations else 0.0
    return figures


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--scenario", default="paper")
    parser.add_argument("--seeds", type=int, default=30)
    parser.add_argument("--hours", type=float, default=8.0)
    args = parser.parse_args(argv)
    rows = [shift_figures(args.scenario, seed, args.hours) for seed in range(1, args.seeds + 1)]
    print(f"scenario {args.scenario!r}, {args.hours:g} h shifts, seeds 1..{args.seeds}")
    print(f"{'measure':28} {'min':>9} {'median':>9} {'max':>9}")
    for name in rows[0]:
        values = [row[name] for row in rows]
        low, mid, high = min(values), statistics.median(values), max(values)
        print(f"{name:28} {low:9.2f} {mid:9.2f} {high:9.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
