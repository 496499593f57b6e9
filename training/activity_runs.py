"""The activity classifier's training data: busy twin half-hours, cut into labelled view clips.

``forgetrace train activity-data --out DIR`` generates one run per seed of the ``handling``
scenario (the paper's shop and cameras in a busy half hour, ``sim/scenarios/handling.yaml``),
each under its own realism (``training.pose_runs.varied_realism``), and cuts every run into
view clips (``training.activity_data``). Runs are split whole: ``VAL_SEEDS`` validate, and the
test runs are days with seeds no training ever used (``TEST_SEEDS``: the handling scenario's and
the ``demo`` and ``paper`` scenarios' evaluation days), so the held-out accuracy is on days,
lighting and workpieces the network never saw.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from sim.generate import generate
from sim.scenario import Scenario, load_scenario
from training.activity_data import ViewClip, export_activity_dataset
from training.pose_runs import EVALUATION_SEED, varied_realism

TRAINING_SEEDS: tuple[int, ...] = tuple(range(201, 213))
VAL_SEEDS: tuple[int, ...] = (211, 212)
TEST_RUNS: tuple[tuple[str, int], ...] = (
    ("handling", EVALUATION_SEED),
    ("demo", EVALUATION_SEED),
    ("paper", EVALUATION_SEED),
)
"""Held-out days: (scenario, seed). Never among the training seeds."""
SCENARIO = "handling"


def activity_scenario(name: str, seed: int) -> Scenario:
    scenario = load_scenario(name)
    return scenario.model_copy(update={"realism": varied_realism(scenario.realism, seed)})


@dataclass(frozen=True)
class ActivityDataRecipe:
    seeds: tuple[int, ...] = TRAINING_SEEDS
    val_seeds: tuple[int, ...] = VAL_SEEDS
    test_runs: tuple[tuple[str, int], ...] = TEST_RUNS
    duration_s: float = 1800.0


def build_activity_dataset(
    recipe: ActivityDataRecipe,
    out: Path,
    *,
    workers: int | None = None,
    reuse: Sequence[Path] = (),
    extra_train: Sequence[Path] = (),
    log: Callable[[str], None] = print,
    pipeline_clips: Callable[[Path], Iterable[ViewClip]] | None = None,
) -> dict[str, Any]:
    """Generate the recipe's runs under ``out/runs`` (kept, reused if present; a run in
    ``reuse`` with the same folder name is used instead of generating it) and cut them into
    the dataset in ``out``; ``out/recipe.json`` records what was done. ``extra_train`` are
    runs generated elsewhere (the pose dataset's days) that are cut for training as well.
    ``pipeline_clips`` also cuts every run as the live pipeline does (``pipeline-<run>``
    shards, ``training.pipeline_clips``)."""
    test_seeds = {seed for _, seed in recipe.test_runs}
    overlap = sorted(test_seeds & set(recipe.seeds))
    if overlap:
        raise ValueError(f"seed(s) {overlap} are held-out test days; keep them out of training")
    test_names = {f"{name}-{seed}" for name, seed in recipe.test_runs}
    for run in extra_train:
        if not (run / "run.json").is_file():
            raise ValueError(f"{run}: not a generated run (no run.json)")
        if run.name in test_names:
            raise ValueError(f"{run}: {run.name} is a held-out test day; keep it out of training")
    plan: dict[str, tuple[str, int, str]] = {}
    for seed in recipe.seeds:
        split = "val" if seed in recipe.val_seeds else "train"
        plan[f"{SCENARIO}-{seed}"] = (SCENARIO, seed, split)
    for scenario_name, seed in recipe.test_runs:
        plan[f"{scenario_name}-{seed}"] = (scenario_name, seed, "test")
    known = {path.name: path for path in reuse}
    runs: dict[str, Path] = {}
    for name, (scenario_name, seed, _) in plan.items():
        run_dir = known.get(name, out / "runs" / name)
        if not (run_dir / "run.json").is_file():
            scenario = activity_scenario(scenario_name, seed)
            if scenario_name != SCENARIO:
                # a test day of another scenario is that scenario's own evaluation day, as
                # ``forgetrace sim generate --scenario NAME --seed N`` makes it
                scenario = load_scenario(scenario_name)
            log(f"generating {name} ({recipe.duration_s:g} s)")
            generate(scenario, seed, recipe.duration_s, run_dir, workers=workers)
        runs[name] = run_dir
    splits = {name: split for name, (_, _, split) in plan.items()}
    for run in extra_train:
        if run.name in runs:
            raise ValueError(f"{run}: a run named {run.name} is already in the dataset")
        runs[run.name] = run
        splits[run.name] = "train"
    summary = export_activity_dataset(runs, out, splits, log, pipeline_clips)
    record = {**summary, "recipe": asdict(recipe), "folders": {k: str(v) for k, v in runs.items()}}
    (out / "recipe.json").write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    return record
