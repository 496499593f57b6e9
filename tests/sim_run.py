"""A small generated run directory, built from the committed twin pieces, for tests that read one.

``build_run`` simulates a scenario for a few minutes, renders every step through the scenario's
cameras and writes what ``forgetrace sim generate`` writes and the readers of a run need:
``cameras/<cam>.mp4`` with ``<cam>.frames.jsonl``, ``truth/annotations/<cam>.jsonl`` (one
``sim.annotate.frame_record`` per frame) and ``sim.truth.write_truth``'s files. No ``site.yaml``
(that needs the calibration step of the generator). Faults (dropouts, freezes) can be put on any
camera, as windows in seconds from the start.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from contextlib import ExitStack
from dataclasses import replace
from pathlib import Path

from sim.annotate import frame_record
from sim.effects import Realism, Window
from sim.operations import Simulation, simulate
from sim.render import Renderer
from sim.scenario import load_scenario, site_for
from sim.truth import write_truth
from sim.video import VideoWriter

SHORT_RUN_SEED = 3
"""The ``demo`` seed of the integration tests' generated run (``short_demo_run``): in its first
``SHORT_RUN_S`` seconds both cranes stand still for a while and one moves on."""
SHORT_RUN_S = 90.0

LIGHT = Realism(sensor_noise_sigma=1.5, smoke_density=0.1, occlusion=0.0, glare=0.5)
"""Mild realism: quick to render, still a camera's image."""


def build_run(
    run_dir: Path,
    seed: int,
    duration_s: float,
    scenario: str = "demo",
    dropouts: Mapping[str, Sequence[Window]] | None = None,
    frozen: Mapping[str, Sequence[Window]] | None = None,
) -> Simulation:
    """Write a run of ``scenario`` into ``run_dir``; returns its simulation (snapshots, truth)."""
    spec = load_scenario(scenario)
    site = site_for(spec)
    simulation = simulate(spec, site, seed, duration_s)
    cameras = [c.pinhole() for c in spec.camera_layout.cameras]
    realism = {
        c.camera_id: replace(
            LIGHT,
            dropouts=tuple((dropouts or {}).get(c.camera_id, ())),
            frozen=tuple((frozen or {}).get(c.camera_id, ())),
        )
        for c in cameras
    }
    renderer = Renderer(site, cameras, realism, seed=seed)
    (run_dir / "truth" / "annotations").mkdir(parents=True, exist_ok=True)
    with ExitStack() as stack:
        writers = {
            c.camera_id: stack.enter_context(
                VideoWriter(
                    run_dir / "cameras" / f"{c.camera_id}.mp4", c.width_px, c.height_px, spec.fps
                )
            )
            for c in cameras
        }
        logs = {
            c.camera_id: stack.enter_context(
                (run_dir / "truth" / "annotations" / f"{c.camera_id}.jsonl").open(
                    "w", encoding="utf-8"
                )
            )
            for c in cameras
        }
        for index, snapshot in enumerate(simulation.snapshots):
            for camera_id, frame in renderer.render(snapshot).items():
                writers[camera_id].write(frame.image, frame.time, frame.status)
                record = frame_record(
                    index, frame.time, frame.status, frame.offset_px, frame.annotations
                )
                logs[camera_id].write(json.dumps(record) + "\n")
    write_truth(simulation.truth, run_dir)
    return simulation
