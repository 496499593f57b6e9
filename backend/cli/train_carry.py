"""``forgetrace train carry-*``: the carry classifier, from twin crops to ONNX.

    forgetrace train carry-data --out DIR [--seeds A-B] [--demo-seeds A-B|none] [--duration D]
                                [--reuse RUN...]
    forgetrace train carry --data DIR [--out models/carry.onnx] [--steps N] [--batch N] [--seed N]
    forgetrace train carry-eval --data DIR [--model models/carry.onnx] [--split test] [--json]

``carry-data`` generates busy twin half-hours (the activity data's days: ``--reuse`` them) and
cuts them into crane crops labelled carrying or empty (``training.carry_runs``). ``carry``
trains the classifier, exports it to ONNX, scores the exported file on the validation and test
runs and writes ``<out>.training.json``. ``carry-eval`` scores an ONNX carry classifier on a
split: per crop, per camera, and the witness's verdicts before and after every true stand.
Exit codes: 0, or 2 for a bad option or input (the message names it).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from backend.cli.common import fail, positive_int, train_log
from backend.cli.sim import duration_argument

DEFAULT_CARRY_MODEL = Path("models/carry.onnx")


def register(commands: Any) -> None:
    from backend.cli.train import parse_seeds

    data = commands.add_parser(
        "carry-data", help="generate busy twin half-hours and cut crane crops, carrying or not"
    )
    data.add_argument("--out", required=True, type=Path, metavar="DIR", help="dataset folder")
    data.add_argument(
        "--seeds", type=parse_seeds, metavar="A-B", help="handling days (201-206,211,212)"
    )
    data.add_argument(
        "--demo-seeds",
        type=lambda text: () if text == "none" else parse_seeds(text),
        metavar="A-B",
        help="demo-camera days (207-210), or none",
    )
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
    data.set_defaults(handler=run_carry_data)

    train = commands.add_parser("carry", help="train the carry classifier on crops")
    train.add_argument("--data", required=True, type=Path, metavar="DIR", help="crop dataset")
    train.add_argument("--out", type=Path, default=DEFAULT_CARRY_MODEL, metavar="FILE")
    train.add_argument("--steps", type=positive_int, metavar="N", help="optimizer steps")
    train.add_argument("--batch", type=positive_int, metavar="N", help="crops per step")
    train.add_argument("--seed", type=int, metavar="N", help="seed of everything random")
    train.set_defaults(handler=run_carry)

    evaluate = commands.add_parser("carry-eval", help="score an ONNX carry classifier")
    evaluate.add_argument("--data", required=True, type=Path, metavar="DIR", help="crop dataset")
    evaluate.add_argument("--model", type=Path, default=DEFAULT_CARRY_MODEL, metavar="FILE")
    evaluate.add_argument("--split", choices=("train", "val", "test"), default="test")
    evaluate.add_argument("--json", action="store_true", help="print the figures as JSON")
    evaluate.set_defaults(handler=run_carry_eval)


def run_carry_data(args: argparse.Namespace) -> int:
    from sim.recording import RecordingError
    from sim.scenario import ScenarioError
    from training.carry_data import CarryDataError
    from training.carry_runs import CarryDataRecipe, build_carry_dataset

    given: dict[str, Any] = {}
    if args.seeds is not None:
        given["seeds"] = args.seeds
    if args.demo_seeds is not None:
        given["demo_seeds"] = args.demo_seeds
    if args.duration is not None:
        given["duration_s"] = args.duration
    try:
        record = build_carry_dataset(
            CarryDataRecipe(**given),
            args.out,
            workers=args.workers,
            reuse=args.reuse,
            log=train_log,
        )
    except (ValueError, ScenarioError, CarryDataError, RecordingError) as exc:
        return fail(str(exc))
    total = sum(sum(per.values()) for per in record["crops"].values())
    print(f"wrote {total} crane crops of {len(record['runs'])} runs to {args.out}")
    return 0


def run_carry(args: argparse.Namespace) -> int:
    from training.carry_data import CarryDataError, read_crops
    from training.carry_train import (
        CarryTrainConfig,
        evaluate_onnx,
        export_carry_onnx,
        train_carry,
    )

    out: Path = args.out
    if out.suffix != ".onnx":
        return fail(f"--out {out}: the model file must end in .onnx")
    options = {"steps": args.steps, "batch": args.batch, "seed": args.seed}
    config = CarryTrainConfig(**{k: v for k, v in options.items() if v is not None})
    try:
        train = read_crops(args.data, "train")
        held_out = {split: read_crops(args.data, split) for split in ("val", "test")}
    except CarryDataError as exc:
        return fail(str(exc))
    started = datetime.now(UTC)
    clock = time.perf_counter()
    net = train_carry(train, config, log=train_log)
    seconds = time.perf_counter() - clock
    export_carry_onnx(net, out)
    scores = {split: evaluate_onnx(out, crops).to_json() for split, crops in held_out.items()}
    record = {
        "model": out.name,
        "trained_at": started.isoformat(timespec="seconds"),
        "command": f"forgetrace train carry --data {args.data} --out {out} "
        f"--steps {config.steps} --batch {config.batch} --seed {config.seed}",
        "dataset": str(args.data),
        "config": asdict(config),
        "net_config": asdict(net.config),
        "training_crops": len(train),
        "training_seconds": round(seconds, 1),
        "evaluation": scores,
    }
    record_path = out.with_suffix(".training.json")
    record_path.write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    test = scores["test"]
    print(
        f"wrote {out} and {record_path} ({seconds / 60:.1f} min); test accuracy: "
        f"{_percent(test['crops']['accuracy'])} per crop, "
        f"{_percent(test['witness']['accuracy'])} of the witness's verdicts"
    )
    return 0


def _percent(share: float | None) -> str:
    return "-" if share is None else f"{100 * share:.1f} %"


def run_carry_eval(args: argparse.Namespace) -> int:
    from training.carry_data import CarryDataError, read_crops
    from training.carry_train import evaluate_onnx
    from workers.carrying import CarryModelError

    try:
        crops = read_crops(args.data, args.split)
        figures = evaluate_onnx(args.model, crops).to_json()
    except (CarryDataError, CarryModelError) as exc:
        return fail(str(exc))
    if args.json:
        print(json.dumps(figures, indent=2))
        return 0
    lines = [f"{args.model.name} on the {args.split} runs of {args.data}"]
    c = figures["crops"]
    lines.append(f"  crops: {_percent(c['accuracy'])} of {c['total']}")
    for camera, t in figures["by_camera"].items():
        lines.append(f"    {camera}: {_percent(t['accuracy'])} of {t['total']}")
    for run, t in figures["by_run"].items():
        lines.append(f"    {run}: {_percent(t['accuracy'])} of {t['total']}")
    w = figures["witness"]
    lines.append(
        f"  witness before/after stands: {_percent(w['accuracy'])} of {w['total']} verdicts "
        f"given ({_percent(w['given_share'])} of {w['asked']} asked)"
    )
    for label, t in figures["handling_by_load_change"].items():
        lines.append(
            f"    {label} stands by load change: {_percent(t['accuracy'])} of {t['total']}"
        )
    print("\n".join(lines))
    return 0
