"""The carry classifier's training data: busy twin half-hours cut into labelled crane crops.

``forgetrace train carry-data --out DIR`` generates the same runs as the activity classifier's
data (the ``handling`` scenario: the paper's shop and cameras, each seed under its own realism,
``training.activity_runs.activity_scenario``), so one set of generated days serves both
(``--reuse``), and half-hours of the ``demo`` scenario, whose cameras stand elsewhere
(``DEMO_SEEDS``, realism varied the same way): the first model, trained on the paper's cameras
alone, was right about 98 % of the crops of the held-out paper day and 85 % of the demo day's.
It cuts every run into carry crops (``training.carry_data``). Runs are split whole:
``VAL_SEEDS`` validate, and the test runs are the ``demo`` and ``paper`` scenarios' evaluation
days (``TEST_RUNS``), which no training uses.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from sim.generate import generate
from sim.scenario import load_scenario
from training.activity_runs import SCENARIO, activity_scenario
from training.carry_data import export_carry_dataset
from training.pose_runs import EVALUATION_SEED

TRAINING_SEEDS: tuple[int, ...] = (201, 202, 203, 204, 205, 206, 211, 212)
"""Of the ``handling`` scenario (the activity data's 201-212 but for 207-210)."""
DEMO_SEEDS: tuple[int, ...] = (207, 208, 209, 210)
VAL_SEEDS: tuple[int, ...] = (210, 211, 212)
TEST_RUNS: tuple[tuple[str, int], ...] = (("demo", EVALUATION_SEED), ("paper", EVALUATION_SEED))


@dataclass(frozen=True)
class CarryDataRecipe:
    seeds: tuple[int, ...] = TRAINING_SEEDS
    demo_seeds: tuple[int, ...] = DEMO_SEEDS
    val_seeds: tuple[int, ...] = VAL_SEEDS
    test_runs: tuple[tuple[str, int], ...] = TEST_RUNS
    duration_s: float = 1800.0


def build_carry_dataset(
    recipe: CarryDataRecipe,
    out: Path,
    *,
    workers: int | None = None,
    reuse: Sequence[Path] = (),
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Generate the recipe's runs under ``out/runs`` (a run in ``reuse`` with the same folder
    name is used instead; one already there is kept) and cut them into the dataset in
    ``out``; ``out/recipe.json`` records what was done."""
    trained = set(recipe.seeds) | set(recipe.demo_seeds)
    overlap = sorted({seed for _, seed in recipe.test_runs} & trained)
    if overlap:
        raise ValueError(f"seed(s) {overlap} are held-out test days; keep them out of training")
    plan: dict[str, tuple[str, int, str]] = {}
    for scenario_name, seeds in ((SCENARIO, recipe.seeds), ("demo", recipe.demo_seeds)):
        for seed in seeds:
            split = "val" if seed in recipe.val_seeds else "train"
            plan[f"{scenario_name}-{seed}"] = (scenario_name, seed, split)
    for name, seed in recipe.test_runs:
        plan[f"{name}-{seed}"] = (name, seed, "test")
    known = {path.name: path for path in reuse}
    runs: dict[str, Path] = {}
    for name, (scenario_name, seed, split) in plan.items():
        run_dir = known.get(name, out / "runs" / name)
        if not (run_dir / "run.json").is_file():
            # a test day is its scenario's own evaluation day, as `forgetrace sim generate
            # --scenario NAME --seed N` makes it; training days vary their realism by seed
            scenario = (
                load_scenario(scenario_name)
                if split == "test"
                else activity_scenario(scenario_name, seed)
            )
            log(f"generating {name} ({recipe.duration_s:g} s)")
            generate(scenario, seed, recipe.duration_s, run_dir, workers=workers)
        runs[name] = run_dir
    splits = {name: split for name, (_, _, split) in plan.items()}
    summary = export_carry_dataset(runs, out, splits, log)
    record = {**summary, "recipe": asdict(recipe), "folders": {k: str(v) for k, v in runs.items()}}
    (out / "recipe.json").write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    return record
