"""Twin rendering speed: milliseconds per camera frame, and what a 2-hour paper run costs.

    .venv/bin/python bench/render.py [--frames N] [--runs R] [--threads T]

Renders ``sim.examples.moving_snapshots`` (two cranes, one carrying a white-hot billet, six
workpieces, doors opening) through the paper's three cameras with every realism effect on
(``Realism()`` defaults: noise, JPEG, drift and flicker, smoke, glare, vibration, hanging
chains), static scene cached, and prints the median over R runs of the wall and CPU time per
frame for the clean render (rasterize + lens remap), the effects, annotations, and the total;
then the implied time for 21,600 frames (2 h x 3 cameras x 1 FPS), excluding video encoding.
The issue's budget: a whole 2-hour run in 5 minutes on the 2-core machine, ~14 ms per frame
including encoding; the renderer's own aim is 10 ms. OpenCV runs on ``--threads`` threads
(default 1: one core, the other is the encoder's).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import cv2

from backend.domain.site import parse_site
from sim.annotate import annotate_targets, targets
from sim.effects import Realism, frame_rng
from sim.examples import moving_snapshots
from sim.layout import default_cameras
from sim.render import Renderer
from sim.scene import dynamic_scene

SITE_FILE = Path(__file__).resolve().parents[1] / "backend" / "sites" / "paper-shop.yaml"
FRAMES_2H = 2 * 3600 * 3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60, help="snapshots per run")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1, help="OpenCV threads")
    args = parser.parse_args()
    cv2.setNumThreads(args.threads)
    site = parse_site(SITE_FILE.read_text(), str(SITE_FILE))
    started = time.perf_counter()
    renderer = Renderer(site, default_cameras(), Realism(), seed=1)
    print(f"setup (static scene cached for 3 cameras): {time.perf_counter() - started:.2f} s")
    snapshots = moving_snapshots(args.frames)
    for snapshot in snapshots[:3]:
        renderer.render(snapshot)  # warm the door cache and NumPy
    parts: dict[str, list[float]] = {
        "scene": [],
        "render": [],
        "effects": [],
        "annotate": [],
        "cpu": [],
    }
    totals = []
    for _ in range(args.runs):
        spent = dict.fromkeys(parts, 0.0)
        run_wall = time.perf_counter()
        run_cpu = time.process_time()
        for snapshot in snapshots:
            elapsed = (snapshot.time - snapshots[0].time).total_seconds()
            t0 = time.perf_counter()
            dynamic = dynamic_scene(site, snapshot)
            found = targets(site, snapshot)
            spent["scene"] += time.perf_counter() - t0
            for view in renderer.views:
                t1 = time.perf_counter()
                clean, depth = view.draw(snapshot, dynamic)
                t2 = time.perf_counter()
                rng = frame_rng(1, view.index, elapsed)
                offset = view.effects.vibration(rng)
                view.effects.apply(clean, elapsed, rng, offset)
                t3 = time.perf_counter()
                annotate_targets(found, view.camera, depth, offset)
                t4 = time.perf_counter()
                spent["render"] += t2 - t1
                spent["effects"] += t3 - t2
                spent["annotate"] += t4 - t3
        frames = len(snapshots) * len(renderer.views)
        totals.append((time.perf_counter() - run_wall) / frames * 1e3)
        parts["cpu"].append((time.process_time() - run_cpu) / frames * 1e3)
        for key in ("scene", "render", "effects", "annotate"):
            parts[key].append(spent[key] / frames * 1e3)
    total = statistics.median(totals)
    print(f"frames per run: {len(snapshots)} snapshots x {len(renderer.views)} cameras")
    for key, label in [
        ("scene", "scene meshes and 3-D targets"),
        ("render", "clean render (rasterize + lens)"),
        ("effects", "realism effects"),
        ("annotate", "2-D annotations"),
    ]:
        print(f"  {label:34s} {statistics.median(parts[key]):6.2f} ms/frame (median)")
    print(f"  {'total wall':34s} {total:6.2f} ms/frame")
    print(
        f"  {'total CPU time of this process':34s} {statistics.median(parts['cpu']):6.2f} ms/frame"
    )
    print(
        f"21,600 frames (2 h, 3 cameras, 1 FPS): {total * FRAMES_2H / 1e3:.0f} s "
        f"(budget 300 s including encoding; aim <= 10 ms/frame: "
        f"{'met' if total <= 10 else 'missed'})"
    )


if __name__ == "__main__":
    main()
