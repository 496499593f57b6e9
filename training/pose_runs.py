"""The pose model's training data: many short twin days, each under its own light and noise.

``forgetrace train pose-data --out DIR`` generates one run per seed (``sim.generate``) and
exports them all as one YOLO-pose dataset (``sim.datasets.export_yolo_pose``), whole runs held
out for validation. A model trained on one day learns that day's smoke and exposure by heart,
so every run draws its realism from its seed (``varied_realism``): sensor noise, JPEG quality,
flicker, the depth and period of the lighting drift, glare, smoke and camera shake, each over a
range a little wider than the scenarios' own, and the runs alternate between the ``demo`` and
``paper`` camera layouts so the model sees cranes from both.

Seeds are part of the record (the model card lists them): the evaluation runs of
``forgetrace train pose-eval`` must use seeds outside them (``TRAINING_SEEDS`` is the default
set; ``EVALUATION_SEED`` is kept out of it on purpose).
"""

from __future__ import annotations

import json
import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from sim.annotate import BoxKind
from sim.datasets import RunSplit, YoloPoseSummary, export_yolo_pose
from sim.generate import generate
from sim.scenario import Realism, Scenario, load_scenario

TRAINING_SEEDS: tuple[int, ...] = tuple(range(101, 117))
"""The default seeds of the training days (16 runs)."""
EVALUATION_SEED = 1001
"""The held-out day of ``pose-eval`` and the closing figures: never among the training seeds."""
SCENARIOS: tuple[str, ...] = ("demo", "paper")
"""Built-in scenarios, taken in turn by seed (their camera layouts differ)."""


def varied_realism(base: Realism, seed: int) -> Realism:
    """``base`` with every degradation drawn afresh from ``seed`` (reproducible, uniform)."""
    rng = random.Random(f"pose-realism-{seed}")
    return base.model_copy(
        update={
            "sensor_noise_sigma": rng.uniform(0.5, 5.0),
            "jpeg_quality": rng.randint(55, 95),
            "flicker_amplitude": rng.uniform(0.0, 0.06),
            "lighting_drift_amplitude": rng.uniform(0.0, 0.3),
            "lighting_drift_period_s": rng.uniform(300.0, 3600.0),
            "glare_strength": rng.uniform(0.0, 1.0),
            "smoke_density": rng.uniform(0.0, 0.45),
            "smoke_plumes": rng.randint(0, 4),
            "vibration_px": rng.uniform(0.0, 1.0),
        }
    )


def training_scenario(seed: int, scenarios: Sequence[str] = SCENARIOS) -> Scenario:
    """The scenario of the training day ``seed``: the layouts in turn, realism from the seed."""
    scenario = load_scenario(scenarios[seed % len(scenarios)])
    return scenario.model_copy(update={"realism": varied_realism(scenario.realism, seed)})


@dataclass(frozen=True)
class PoseDataRecipe:
    seeds: tuple[int, ...] = TRAINING_SEEDS
    duration_s: float = 900.0
    every_nth: int = 3
    """Consecutive frames at 1 FPS are near duplicates; every third keeps the variety."""
    val_fraction: float = 0.2
    boxes: BoxKind = "projected"
    """Crane box labels (``sim.annotate.BoxKind``)."""


def build_pose_dataset(
    recipe: PoseDataRecipe,
    out: Path,
    *,
    workers: int | None = None,
    log: Callable[[str], None] = print,
) -> YoloPoseSummary:
    """Generate the recipe's runs under ``out/runs`` (kept, reused if present) and export them
    as a YOLO-pose dataset into ``out``; ``out/recipe.json`` records what was done."""
    if EVALUATION_SEED in recipe.seeds:
        raise ValueError(f"seed {EVALUATION_SEED} is the evaluation day; keep it out of training")
    runs_dir = out / "runs"
    run_dirs = []
    for seed in recipe.seeds:
        scenario = training_scenario(seed)
        run_dir = runs_dir / f"{scenario.name}-{seed}"
        if not (run_dir / "run.json").is_file():
            log(f"generating {run_dir.name} ({recipe.duration_s:g} s)")
            generate(scenario, seed, recipe.duration_s, run_dir, workers=workers)
        run_dirs.append(run_dir)
    summary = export_yolo_pose(
        run_dirs,
        out,
        split=RunSplit(val_fraction=recipe.val_fraction),
        every_nth=recipe.every_nth,
        overwrite=True,
        boxes=recipe.boxes,
    )
    record = {
        "seeds": list(recipe.seeds),
        "scenarios": {d.name: d.name.rsplit("-", 1)[0] for d in run_dirs},
        "duration_s": recipe.duration_s,
        "every_nth": recipe.every_nth,
        "val_fraction": recipe.val_fraction,
        "boxes": recipe.boxes,
        "summary": summary.to_json(),
    }
    (out / "recipe.json").write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    return summary
