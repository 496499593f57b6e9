"""``forgetrace train activity-*``: the activity classifier, from twin clips to ONNX.

    forgetrace train activity-data --out DIR [--seeds A-B] [--duration D] [--reuse RUN...]
                                   [--train-runs RUN...] [--pipeline-clips POSE_MODEL]
    forgetrace train activity --data DIR [--also-train DIR...] [--out models/activity.onnx]
                              [--variant V] ...
    forgetrace train activity-eval --data DIR [--model FILE] [--split test] [--json]
                                   [--symmetries mirror|reverse|mirror,reverse|none]
    forgetrace train activity-ablation --data DIR [--epochs N] [--json FILE]

``activity-data`` generates busy twin half-hours and cuts them into labelled view clips
(``training.activity_runs``). ``activity`` trains one classifier variant (``plain``, ``nst`` or
``kpga`` with lambda ``--ssim-weight``), exports it to ONNX, scores the exported file on the
validation and test runs and writes ``<out>.training.json``; ``--also-train`` adds the training
clips of more datasets (one cut with another proposal rule, a plant's own clips).
``activity-eval`` scores an ONNX classifier on a split (``--symmetries``: each clip averaged
with its mirror image, played backwards, both or neither; the pipeline's by default,
``workers.clip_symmetries.DEFAULT_SYMMETRIES``).
``activity-ablation`` trains the paper's Table 5 row for this backbone (plain, NST-only, KPGA
with lambda 0.1, 1 and 5) with one configuration and prints the accuracy of each on the
held-out test runs, per class and overall.
Exit codes: 0, or 2 for a bad option or input (the message names it).
"""

from __future__ import annotations

import argparse
import functools
import json
import time
from collections.abc import Sequence
from dataclasses import asdict
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from backend.cli.common import fail, positive_int, train_log
from backend.cli.sim import duration_argument
from workers.clip_symmetries import DEFAULT_SYMMETRIES, format_symmetries

DEFAULT_ACTIVITY_MODEL = Path("models/activity.onnx")
ABLATION: tuple[tuple[str, str, float], ...] = (
    ("plain", "plain", 0.0),
    ("NST-only", "nst", 0.0),
    ("KPGA lambda=0.1", "kpga", 0.1),
    ("KPGA lambda=1", "kpga", 1.0),
    ("KPGA lambda=5", "kpga", 5.0),
)
"""Table 5's columns, in the paper's order (the order the table is printed in)."""
SHIPPED_ROW = "KPGA lambda=1"
"""The paper's choice, trained first so its file is there soonest; chosen before any result."""


def register(commands: Any) -> None:
    from backend.cli.train import parse_seeds

    data = commands.add_parser(
        "activity-data", help="generate busy twin half-hours and cut labelled activity clips"
    )
    data.add_argument("--out", required=True, type=Path, metavar="DIR", help="dataset folder")
    data.add_argument("--seeds", type=parse_seeds, metavar="A-B", help="training days (201-212)")
    data.add_argument("--duration", type=duration_argument, metavar="D", help="per run (30m)")
    data.add_argument("--workers", type=positive_int, metavar="N", help="render processes")
    data.add_argument(
        "--reuse",
        nargs="*",
        type=Path,
        default=[],
        metavar="RUN",
        help="already generated runs to use instead of generating a run of the same name",
    )
    data.add_argument(
        "--train-runs",
        nargs="*",
        type=Path,
        default=[],
        metavar="RUN",
        help="more generated runs to cut for training, e.g. the pose dataset's days",
    )
    data.add_argument(
        "--pipeline-clips",
        type=Path,
        metavar="POSE_MODEL",
        help="also cut every run the way the live pipeline does, with this pose model "
        "(a pipeline-<run> shard of its proposals' clips, labelled from the truth)",
    )
    data.add_argument(
        "--threads", type=positive_int, default=1, metavar="N", help="pose threads (1)"
    )
    data.set_defaults(handler=run_activity_data)

    train = commands.add_parser("activity", help="train the activity classifier on clips")
    train.add_argument("--data", required=True, type=Path, metavar="DIR", help="clip dataset")
    train.add_argument("--out", type=Path, default=DEFAULT_ACTIVITY_MODEL, metavar="FILE")
    _training_options(train)
    train.add_argument("--variant", choices=("plain", "nst", "kpga"), default="kpga")
    train.add_argument("--ssim-weight", type=float, metavar="L", help="lambda of eq. 11 (1)")
    train.set_defaults(handler=run_activity)

    evaluate = commands.add_parser("activity-eval", help="score an ONNX activity classifier")
    evaluate.add_argument("--data", required=True, type=Path, metavar="DIR", help="clip dataset")
    evaluate.add_argument("--model", type=Path, default=DEFAULT_ACTIVITY_MODEL, metavar="FILE")
    evaluate.add_argument("--split", choices=("train", "val", "test"), default="test")
    evaluate.add_argument("--json", action="store_true", help="print the figures as JSON")
    evaluate.add_argument(
        "--symmetries",
        default=format_symmetries(DEFAULT_SYMMETRIES),
        metavar="S[,S]",
        help="average each clip with these turns of it: mirror, reverse, or none "
        f"(default {format_symmetries(DEFAULT_SYMMETRIES)}, the pipeline's)",
    )
    evaluate.set_defaults(handler=run_activity_eval)

    ablation = commands.add_parser(
        "activity-ablation", help="Table 5: plain, NST-only and KPGA (lambda 0.1, 1, 5)"
    )
    ablation.add_argument("--data", required=True, type=Path, metavar="DIR", help="clip dataset")
    _training_options(ablation)
    ablation.add_argument("--json", type=Path, metavar="FILE", help="also write the figures here")
    ablation.add_argument(
        "--models",
        type=Path,
        metavar="DIR",
        help="export every row's model here (activity-<row>.onnx with its training record)",
    )
    ablation.set_defaults(handler=run_activity_ablation)


def _training_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--also-train",
        nargs="+",
        type=Path,
        default=[],
        metavar="DIR",
        help="more clip datasets whose training clips are trained on too (a clip in several "
        "counts once; their held-out runs are not used: --data's are)",
    )
    parser.add_argument("--epochs", type=positive_int, metavar="N", help="passes over the data")
    parser.add_argument("--batch", type=positive_int, metavar="N", help="clips per step")
    parser.add_argument("--seed", type=int, metavar="N", help="seed of everything random")


def run_activity_data(args: argparse.Namespace) -> int:
    from sim.scenario import ScenarioError
    from training.activity_data import ActivityDataError
    from training.activity_runs import ActivityDataRecipe, build_activity_dataset
    from training.pipeline_clips import extract_pipeline_clips
    from workers.pose import PoseModelError
    from workers.sources import SourceError

    given: dict[str, Any] = {}
    if args.seeds is not None:
        given["seeds"] = args.seeds
    if args.duration is not None:
        given["duration_s"] = args.duration
    cut = None
    if args.pipeline_clips is not None:
        if not args.pipeline_clips.is_file():
            return fail(f"--pipeline-clips {args.pipeline_clips}: no such pose model")
        cut = functools.partial(
            extract_pipeline_clips,
            pose_model=args.pipeline_clips,
            threads=args.threads,
            log=train_log,
        )
    try:
        record = build_activity_dataset(
            ActivityDataRecipe(**given),
            args.out,
            workers=args.workers,
            reuse=args.reuse,
            extra_train=args.train_runs,
            log=train_log,
            pipeline_clips=cut,
        )
    except (ValueError, ScenarioError, ActivityDataError, PoseModelError, SourceError) as exc:
        return fail(str(exc))
    total = sum(sum(per.values()) for per in record["clips"].values())
    print(f"wrote {total} view clips of {len(record['runs'])} runs to {args.out}")
    return 0


def _config(args: argparse.Namespace, variant: str, ssim_weight: float | None) -> Any:
    from training.activity_train import ActivityTrainConfig

    options = {"epochs": args.epochs, "batch": args.batch, "seed": args.seed}
    options = {k: v for k, v in options.items() if v is not None}
    if ssim_weight is not None:
        options["ssim_weight"] = ssim_weight
    return ActivityTrainConfig(variant=variant, **options)  # type: ignore[arg-type]


def run_activity(args: argparse.Namespace) -> int:
    from training.activity_data import (
        ActivityDataError,
        has_split,
        read_clips,
        read_training_clips,
    )

    out: Path = args.out
    if out.suffix != ".onnx":
        return fail(f"--out {out}: the model file must end in .onnx")
    if args.ssim_weight is not None and args.ssim_weight < 0:
        return fail(f"--ssim-weight {args.ssim_weight}: lambda must not be negative")
    config = _config(args, args.variant, args.ssim_weight)
    try:
        train = read_training_clips([args.data, *args.also_train])
        held_out = {"test": read_clips(args.data, "test")}
        if has_split(args.data, "val"):  # optional: no decision is taken on it
            held_out = {"val": read_clips(args.data, "val"), **held_out}
    except ActivityDataError as exc:
        return fail(str(exc))
    record = _train_and_export(train, held_out, config, out, args.data, args.also_train)
    record_path = out.with_suffix(".training.json")
    test = record["evaluation"]["test"]
    minutes = record["training_seconds"] / 60
    print(
        f"wrote {out} and {record_path} ({minutes:.1f} min); test accuracy: "
        f"{_percent(test['intervals']['overall'])} per interval, "
        f"{_percent(test['view_clips']['overall'])} per view clip"
    )
    return 0


def _train_and_export(
    train: Any,
    held_out: dict[str, Any],
    config: Any,
    out: Path,
    data: Path,
    also_train: Sequence[Path] = (),
) -> dict[str, Any]:
    """Train, export to ``out``, score the exported file on ``held_out`` and write
    ``<out>.training.json``; returns that record."""
    from training.activity_eval import evaluate_onnx
    from training.activity_train import export_activity_onnx, train_activity

    also = "".join(f" {path}" for path in also_train)
    started = datetime.now(UTC)
    clock = time.perf_counter()
    net = train_activity(train, config, log=train_log)
    seconds = time.perf_counter() - clock
    export_activity_onnx(net, out)
    scores = {split: evaluate_onnx(out, clips).to_json() for split, clips in held_out.items()}
    record = {
        "model": out.name,
        "trained_at": started.isoformat(timespec="seconds"),
        "command": (
            f"forgetrace train activity --data {data}"
            + (f" --also-train{also}" if also else "")
            + f" --out {out} --variant {config.variant} "
            f"--ssim-weight {config.ssim_weight:g} --epochs {config.epochs} "
            f"--batch {config.batch} --seed {config.seed}"
        ),
        "dataset": str(data),
        "also_trained_on": [str(path) for path in also_train],
        "config": asdict(config),
        "net_config": asdict(net.config),
        "training_clips": len(train),
        "training_seconds": round(seconds, 1),
        "evaluation": scores,
    }
    record_path = out.with_suffix(".training.json")
    record_path.write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    return record


def run_activity_eval(args: argparse.Namespace) -> int:
    from training.activity_data import ActivityDataError, read_clips
    from training.activity_eval import evaluate_onnx
    from workers.activity import ActivityModelError
    from workers.clip_symmetries import parse_symmetries

    try:
        symmetries = parse_symmetries(args.symmetries)
    except ValueError as exc:
        return fail(f"--symmetries: {exc}")
    try:
        clips = read_clips(args.data, args.split)
        evaluation = evaluate_onnx(args.model, clips, symmetries=symmetries)
    except (ActivityDataError, ActivityModelError) as exc:
        return fail(str(exc))
    figures = evaluation.to_json()
    if args.json:
        print(json.dumps(figures, indent=2))
    else:
        rows = [(f"{args.model.name} ({args.split})", figures)]
        rows += [(f"  {source} clips", f) for source, f in figures.get("by_source", {}).items()]
        print(table(rows))
    return 0


def run_activity_ablation(args: argparse.Namespace) -> int:
    from training.activity_data import ActivityDataError, read_clips, read_training_clips
    from training.activity_train import evaluate, train_activity

    try:
        train = read_training_clips([args.data, *args.also_train])
        test = read_clips(args.data, "test")
    except ActivityDataError as exc:
        return fail(str(exc))
    figures_of: dict[str, dict[str, Any]] = {}
    order = sorted(ABLATION, key=lambda row: row[0] != SHIPPED_ROW)
    for name, variant, weight in order:
        config = _config(args, variant, weight)
        train_log(f"ablation: {name}")
        if args.models is not None:
            out = args.models / f"activity-{_slug(name)}.onnx"
            record = _train_and_export(
                train, {"test": test}, config, out, args.data, args.also_train
            )
            figures = dict(record["evaluation"]["test"])
            figures["training_seconds"] = record["training_seconds"]
            figures["model"] = str(out)
        else:
            clock = time.perf_counter()
            net = train_activity(train, config, log=train_log)
            figures = evaluate(net, test).to_json()
            figures["training_seconds"] = round(time.perf_counter() - clock, 1)
        figures["config"] = asdict(config)
        figures_of[name] = figures
    rows = [(name, figures_of[name]) for name, _, _ in ABLATION]
    print(table(rows))
    if args.json is not None:
        args.json.write_text(json.dumps(dict(rows), indent=2) + "\n", encoding="utf-8")
    return 0


def _slug(row: str) -> str:
    """``KPGA lambda=0.1`` -> ``kpga-lambda-0.1``: a file name for a row."""
    return row.lower().replace(" ", "-").replace("=", "-")


def _percent(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f} %"


def table(rows: list[tuple[str, dict[str, Any]]]) -> str:
    """Accuracy per class and overall, per interval (views fused) and per view clip."""
    header = (
        f"{'model':<28} {'intervals':>9} {'grasp':>7} {'release':>7} {'none':>7}"
        f" {'views':>7} {'n':>5}"
    )
    lines = [header, "-" * len(header)]
    for name, figures in rows:
        fused, views = figures["intervals"], figures["view_clips"]
        per = fused["per_class"]
        lines.append(
            f"{name:<28} {_percent(fused['overall']):>9} {_percent(per['grasp']):>7}"
            f" {_percent(per['release']):>7} {_percent(per['none']):>7}"
            f" {_percent(views['overall']):>7} {fused['count']:>5}"
        )
    lines.append("intervals: a proposal's views fused (mean probability); n: intervals scored")
    return "\n".join(lines)
