"""``forgetrace train``: the project's models, trained here from the twin (DESIGN.md).

    forgetrace train pose-data --out DIR [--seeds A-B] [--duration D] [--every-nth N]
        [--boxes projected|visible]
    forgetrace train pose --data DIR [--out models/pose.onnx] [--work DIR] [--steps N] ...
    forgetrace train pose-eval --model FILE RUN... [--every-nth N] [--boxes projected|visible]
        [--json]
    forgetrace train activity-data | activity | activity-eval | activity-ablation
      (backend.cli.train_activity)
    forgetrace train carry-data | carry | carry-eval (backend.cli.train_carry)

``pose-data`` generates one twin day per seed, each under its own light and noise, and exports
them as one YOLO-pose dataset (``training.pose_runs``). ``pose`` trains the pose network on it
(``training.pose_train``, resumable: the work folder keeps a checkpoint), exports the ONNX model
and writes ``<out>.training.json`` beside it (configuration, dataset, losses, wall time).
``pose-eval`` measures a pose model on twin runs (``training.pose_eval``). These need the
``training`` extra (PyTorch); ``pose-eval`` needs only ONNX Runtime. Exit codes: 0 on success,
2 for a bad option or input (the message names it).
"""

from __future__ import annotations

import argparse
import json
import re
import time
from dataclasses import asdict
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from backend.cli.common import fail, positive_int, train_log
from backend.cli.sim import duration_argument

DEFAULT_MODEL = Path("models/pose.onnx")
_SEED_RANGE = re.compile(r"^\s*(\d+)\s*(?:-\s*(\d+))?\s*$")


def parse_seeds(text: str) -> tuple[int, ...]:
    """``101-116``, ``5`` or ``1,2,7-9`` -> the seeds, in order, without repeats."""
    seeds: list[int] = []
    for part in text.split(","):
        match = _SEED_RANGE.match(part)
        if not match:
            raise argparse.ArgumentTypeError(f"not a seed or range of seeds: {part!r} (101-116)")
        first = int(match.group(1))
        last = int(match.group(2) or first)
        if last < first:
            raise argparse.ArgumentTypeError(f"an empty range of seeds: {part!r}")
        seeds += [s for s in range(first, last + 1) if s not in seeds]
    return tuple(seeds)


def _given(options: dict[str, Any]) -> dict[str, Any]:
    """The options the user set; the rest keep their dataclass defaults."""
    return {name: value for name, value in options.items() if value is not None}


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must lie in [0, 1]: {text!r}")
    return value


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("train", help="train the project's models from the twin")
    commands = parser.add_subparsers(dest="train_command", required=True, metavar="MODEL")
    register_pose_data(commands)
    register_pose(commands)
    register_pose_eval(commands)
    from backend.cli import train_activity, train_carry

    train_activity.register(commands)
    train_carry.register(commands)


def register_pose_data(commands: Any) -> None:
    # Defaults are the recipe's own (None here); importing it would load the renderer for
    # every forgetrace command.
    parser = commands.add_parser(
        "pose-data",
        help="generate twin days under varied light and noise and export a YOLO-pose dataset",
    )
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="dataset folder")
    parser.add_argument(
        "--seeds",
        type=parse_seeds,
        metavar="A-B",
        help="training days' seeds (default 101-116)",
    )
    parser.add_argument(
        "--duration",
        type=duration_argument,
        metavar="D",
        help="shop time per day: 15m, 900 (default 15m)",
    )
    parser.add_argument(
        "--every-nth",
        type=positive_int,
        metavar="N",
        help="keep every N-th frame (default 3)",
    )
    parser.add_argument("--workers", type=positive_int, metavar="N", help="render processes")
    parser.add_argument(
        "--boxes",
        choices=("projected", "visible"),
        help="crane box labels: the whole assembly's projection (default) or the part each "
        "frame shows",
    )
    parser.set_defaults(handler=run_pose_data)


def run_pose_data(args: argparse.Namespace) -> int:
    from sim.datasets import DatasetError
    from training.pose_runs import EVALUATION_SEED, PoseDataRecipe, build_pose_dataset

    given = {
        "seeds": args.seeds,
        "duration_s": args.duration,
        "every_nth": args.every_nth,
        "boxes": args.boxes,
    }
    recipe = PoseDataRecipe(**_given(given))
    if EVALUATION_SEED in recipe.seeds:
        return fail(f"--seeds: {EVALUATION_SEED} is the held-out evaluation day; leave it out")
    try:
        summary = build_pose_dataset(recipe, args.out, workers=args.workers, log=train_log)
    except DatasetError as exc:
        return fail(str(exc))
    print(json.dumps(summary.to_json(), indent=2))
    return 0


def register_pose(commands: Any) -> None:
    # Defaults are TrainConfig's (None here): importing it here would load PyTorch.
    parser = commands.add_parser(
        "pose", help="train the pose network on a YOLO-pose dataset and export it to ONNX"
    )
    parser.add_argument(
        "--data", required=True, type=Path, metavar="DIR", help="a YOLO-pose dataset folder"
    )
    parser.add_argument(
        "--out", type=Path, default=DEFAULT_MODEL, metavar="FILE", help="the ONNX model to write"
    )
    parser.add_argument(
        "--work",
        type=Path,
        metavar="DIR",
        help="checkpoint folder; training resumes from it (default: var/train/<out name>)",
    )
    parser.add_argument("--steps", type=positive_int, metavar="N", help="optimizer steps")
    parser.add_argument("--batch", type=positive_int, metavar="N", help="crops per step")
    parser.add_argument("--crop", type=positive_int, metavar="PX", help="training crop side")
    parser.add_argument("--seed", type=int, metavar="N", help="seed of everything random")
    parser.set_defaults(handler=run_pose)


def run_pose(args: argparse.Namespace) -> int:
    from training.pose_data import PoseDataError
    from training.pose_train import TrainConfig, export_onnx, load_average, train_pose

    out: Path = args.out
    if out.suffix != ".onnx":
        return fail(f"--out {out}: the model file must end in .onnx")
    if args.crop is not None and args.crop % 32:
        return fail(f"--crop {args.crop}: must be a multiple of 32 (the network's coarsest stride)")
    work: Path = args.work or Path("var/train") / out.stem
    given = {"steps": args.steps, "batch": args.batch, "crop": args.crop, "seed": args.seed}
    config = TrainConfig(**_given(given))
    started = datetime.now(UTC)
    try:
        result = train_pose(args.data, work, config, log=train_log)
    except (PoseDataError, ValueError) as exc:
        return fail(str(exc))
    clock = time.perf_counter()
    export_onnx(load_average(result.checkpoint), out, config.input_height, config.input_width)
    recipe_path = args.data / "recipe.json"
    record = {
        "model": out.name,
        "trained_at": started.isoformat(timespec="seconds"),
        "command": _pose_command(args, config),
        "dataset": str(args.data),
        "dataset_recipe": json.loads(recipe_path.read_text()) if recipe_path.is_file() else None,
        "config": asdict(config),
        "steps": result.steps,
        "training_seconds_this_call": round(result.seconds, 1),
        "export_seconds": round(time.perf_counter() - clock, 1),
        "final_losses": {k: round(v, 5) for k, v in result.final_losses.items()},
    }
    record_path = out.with_suffix(".training.json")
    record_path.write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {out} and {record_path} ({result.steps} steps, {result.seconds / 60:.1f} min)")
    return 0


def _pose_command(args: argparse.Namespace, config: Any) -> str:
    """The command line that reproduces this training, every setting spelt out."""
    return (
        f"forgetrace train pose --data {args.data} --out {args.out} --steps {config.steps} "
        f"--batch {config.batch} --crop {config.crop} --seed {config.seed}"
    )


def register_pose_eval(commands: Any) -> None:
    parser = commands.add_parser(
        "pose-eval", help="measure a pose model on twin runs (box and keypoint mAP@0.5, P, R)"
    )
    parser.add_argument(
        "--model", type=Path, default=DEFAULT_MODEL, metavar="FILE", help="the ONNX pose model"
    )
    parser.add_argument("runs", nargs="+", type=Path, metavar="RUN", help="generated run folders")
    parser.add_argument(
        "--every-nth", type=positive_int, default=1, metavar="N", help="score every N-th frame"
    )
    parser.add_argument(
        "--conf",
        type=_fraction,
        default=0.25,
        metavar="C",
        help="detection confidence for precision and recall (default 0.25)",
    )
    parser.add_argument(
        "--boxes",
        choices=("projected", "visible"),
        default="projected",
        help="score crane boxes against the whole assembly's projection (default) or the part "
        "each frame shows",
    )
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    parser.set_defaults(handler=run_pose_eval)


def run_pose_eval(args: argparse.Namespace) -> int:
    from training.pose_eval import command

    return command(args)
