"""``forgetrace sim``: the digital twin's commands (DESIGN.md, 'Command line contracts').

    forgetrace sim generate --scenario NAME|FILE --seed N [--duration D] --out DIR [--force]
    forgetrace sim preview DIR [--count N]
    forgetrace sim localize DIR [--model FILE] [--floor-model M] [--json]
    forgetrace sim evaluate DIR [--model FILE] [--activity-model FILE] [--streaming]
                                [--reach-ins-at-close]
                                [--no-corrections] [--operator-delay S] [--json]
                                [--out FACTS.jsonl] [--trace DIR]

``generate`` writes a run folder (``sim.generate``): ``DIR/site.yaml`` (the calibrated site),
``DIR/cameras/<id>.mp4``, ``DIR/truth/`` (events, facts and everything else the truth needs)
and ``DIR/run.json``. D is ``2h``, ``90m``, ``45s`` or plain seconds; without it the
scenario's own length. It refuses a DIR that is not empty unless ``--force`` (which removes a
previous run's files there, and nothing else). ``preview`` writes a contact sheet per camera
(``DIR/preview/<id>.png``, ground truth drawn over the frames) and prints their paths.

``evaluate`` runs the real pipeline (``workers.pipeline.SitePipeline``: pose, tracking,
localization, proposals, clips, the activity classifier) over DIR's camera videos as fast as the
machine allows, embedded (facts collected in memory). It registers the workpieces as an MES feed
would (every fact of ``DIR/truth/facts.jsonl`` that perception does not produce: registrations,
dispatches; never the true ``ActivityObserved``), folds those and the detected primitives through
the real FSM, and prints ``forgetrace evaluate``'s report against ``DIR/truth/events.jsonl``,
plus ``throughput`` (the real-time factor: shop seconds over wall seconds), ``latency_breakdown``
(the paper's Table 6 over the matched events), ``pipeline`` (counts) and ``events`` (detected
and true events by type, Fails per 100 handling events). Each Fail is corrected ``--operator-delay``
seconds later from the truth, as the paper's validation corrected its Fails by hand
(``sim.operator``); ``--no-corrections`` lets every Fail stand. Latency is charged as if the videos
were read at real pace: a fact counts as committed at the time of the frame whose step decided
it plus the wall seconds that step had taken (``workers.pipeline.Decision``); that is its
``recorded``, from which ``evaluate`` measures latency.

Each sub-sub-command is one ``register_*`` function (its parser, with ``handler`` set to a
function taking the parsed arguments and returning the exit code), listed in ``COMMANDS``:
adding one is a function and a line. Exit codes: 0 on success, 2 for a usage error (unknown
scenario, bad duration, a folder in the way), 1 when the twin itself fails.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from backend.cli.common import fail, positive_int
from workers.clip_symmetries import DEFAULT_SYMMETRIES, format_symmetries

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
_DURATION = re.compile(r"^\s*(\d+(?:\.\d*)?|\.\d+)\s*([hms]?)\s*$", re.IGNORECASE)
_UNIT_S = {"h": 3600.0, "m": 60.0, "s": 1.0, "": 1.0}


def parse_duration(text: str) -> float:
    """Seconds from ``2h``, ``90m``, ``45s`` or ``7200``; ``ValueError`` for anything else."""
    match = _DURATION.match(text)
    if not match:
        raise ValueError(
            f"not a duration: {text!r} (give hours, minutes or seconds: 2h, 90m, 45s or 7200)"
        )
    seconds = float(match.group(1)) * _UNIT_S[match.group(2).lower()]
    if not math.isfinite(seconds) or seconds <= 0:
        raise ValueError(f"a duration must be longer than zero: {text!r}")
    return seconds


def duration_argument(text: str) -> float:
    """An argparse type: ``parse_duration``."""
    try:
        return parse_duration(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def register_generate(commands: Any) -> None:
    parser = commands.add_parser(
        "generate",
        help="simulate, render and calibrate a seeded day of the twin into a run folder",
        description=(
            "Simulate a scenario from a seed, render every camera into video with its realism "
            "and faults, write the exact ground truth, and calibrate the cameras from a "
            "surveyed set of landmarks with the product's own routine (DIR/site.yaml)."
        ),
    )
    parser.add_argument(
        "--scenario",
        required=True,
        metavar="NAME|FILE",
        help="a built-in scenario (paper, demo) or a scenario YAML file",
    )
    parser.add_argument("--seed", required=True, type=int, metavar="N", help="the random seed")
    parser.add_argument(
        "--duration",
        type=duration_argument,
        metavar="D",
        help="shop time to generate: 2h, 90m, 45s or seconds (default: the scenario's)",
    )
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="the run folder")
    parser.add_argument(
        "--force",
        action="store_true",
        help="write into a folder that is not empty, replacing a previous run's files",
    )
    parser.add_argument(
        "--workers",
        type=positive_int,
        metavar="N",
        help="render processes (default: one per core)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    parser.set_defaults(handler=run_generate)


def run_generate(args: argparse.Namespace) -> int:
    from sim.generate import OUTPUTS, GenerateError, clear_run, generate
    from sim.scenario import ScenarioError, load_scenario
    from sim.video import VideoError

    out: Path = args.out
    if out.exists() and not out.is_dir():
        return fail(f"--out {out}: exists and is not a folder")
    if out.is_dir():
        entries = sorted(p.name for p in out.iterdir())
        if entries and not args.force:
            shown = ", ".join(entries[:5]) + (", ..." if len(entries) > 5 else "")
            return fail(
                f"--out {out}: the folder is not empty ({shown}); choose an empty or new "
                "folder, or pass --force to replace a previous run there"
            )
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        return fail(f"--scenario: {exc}")
    if args.force and out.is_dir():
        clear_run(out)
        leftover = [p.name for p in out.iterdir() if p.name not in OUTPUTS]
        if leftover:
            print(
                f"forgetrace: keeping other files in {out}: {', '.join(leftover)}", file=sys.stderr
            )
    progress = None if args.quiet else _progress_printer()
    try:
        report = generate(scenario, args.seed, args.duration, out, progress, workers=args.workers)
    except ScenarioError as exc:
        return fail(f"--scenario {args.scenario}: {exc}")
    except (GenerateError, VideoError, OSError) as exc:
        print(f"forgetrace: sim generate failed: {exc}", file=sys.stderr)
        return EXIT_FAILED
    hours = report.duration_s / 3600
    print(
        f"generated {report.scenario!r}, seed {report.seed}: {hours:.2f} h of shop time from "
        f"{report.start:%Y-%m-%d %H:%M} UTC, {len(report.cameras)} camera(s), {report.frames} "
        f"frames in {report.wall_s:.1f} s ({report.realtime_factor:.0f}x real time)"
    )
    for camera in report.cameras:
        faults = (
            f", {camera.dropped} dropped, {camera.frozen} frozen"
            if (camera.dropped or camera.frozen)
            else ""
        )
        print(f"  {camera.video}: {camera.frames} frames{faults}")
    for fit in report.calibration:
        print(
            f"  calibrated {fit.camera_id}: {fit.floor_points} floor points, {fit.height_points} "
            f"height points, reprojection RMS {fit.reprojection_rms_px:.2f} px"
        )
    print(f"  site: {out / 'site.yaml'}; truth: {out / 'truth'}")
    for warning in report.warnings:
        print(f"forgetrace: warning: {warning}", file=sys.stderr)
    return EXIT_OK


def _progress_printer() -> Callable[[str, int, int], None]:
    shown: dict[str, int] = {}

    def show(stage: str, done: int, total: int) -> None:
        percent = 100 * done // max(1, total)
        if stage == "render" and done < total and percent - shown.get(stage, -100) < 10:
            return
        shown[stage] = percent
        detail = f" {done}/{total} frames ({percent}%)" if stage == "render" else ""
        print(f"sim generate: {stage}{detail}", file=sys.stderr, flush=True)

    return show


def register_preview(commands: Any) -> None:
    parser = commands.add_parser(
        "preview",
        help="write a contact sheet of each camera of a run, with the ground truth drawn on it",
        description=(
            "For every DIR/cameras/<id>.mp4, a PNG grid of evenly spaced frames with the 2-D "
            "ground truth of DIR/truth/annotations/<id>.jsonl drawn over them, in DIR/preview/."
        ),
    )
    parser.add_argument("run", type=Path, metavar="DIR", help="a folder sim generate wrote")
    parser.add_argument(
        "--count", type=positive_int, default=12, metavar="N", help="frames per sheet (default 12)"
    )
    parser.set_defaults(handler=run_preview)


def run_preview(args: argparse.Namespace) -> int:
    from sim.preview import preview_run

    run: Path = args.run
    if not (run / "cameras").is_dir():
        return fail(f"{run}: not a generated run (no cameras/ folder); run `sim generate` first")
    try:
        sheets = preview_run(run, count=args.count)
    except (ValueError, OSError) as exc:
        return fail(f"{run}: {exc}")
    if not sheets:
        return fail(f"{run}: no videos in {run / 'cameras'}")
    for sheet in sheets:
        print(sheet)
    return EXIT_OK


def register_export(commands: Any) -> None:
    from sim.datasets_cli import add_export_arguments

    parser = commands.add_parser(
        "export",
        help="turn generated runs into training datasets (YOLO pose, activity clips)",
        description="Export runs to the Ultralytics YOLO pose format or to activity clips.",
    )
    add_export_arguments(parser)


def register_localize(commands: Any) -> None:
    parser = commands.add_parser(
        "localize",
        help="run pose, tracking and floor localization over a run and score the cranes' 3-D fix",
        description=(
            "Decode DIR's camera videos in step, run the pose model, SORT and the multi-view "
            "floor localization on DIR/site.yaml, and compare every crane position with the "
            "truth (sim.perception_eval): xy and height errors where a longitudinal and a "
            "transverse camera see the crane, identity errors, and the real-time factor."
        ),
    )
    parser.add_argument("run", type=Path, metavar="DIR", help="a folder sim generate wrote")
    parser.add_argument(
        "--model",
        type=Path,
        default=Path("models/pose.onnx"),
        metavar="FILE",
        help="the ONNX pose model (default models/pose.onnx)",
    )
    parser.add_argument(
        "--floor-model",
        choices=("homography", "projective"),
        help="override the site's localization model",
    )
    parser.add_argument(
        "--threads",
        type=positive_int,
        default=1,
        metavar="N",
        help="ONNX Runtime threads (default 1)",
    )
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.set_defaults(handler=run_localize)


def run_localize(args: argparse.Namespace) -> int:
    import json

    from backend.domain.site import SiteError
    from backend.sites import load_site
    from sim.perception_eval import PerceptionEvalError, evaluate_perception
    from workers.perception import pipeline_estimator
    from workers.pose import PoseModelError

    try:
        site = load_site(args.run / "site.yaml")
    except SiteError as exc:
        return fail(str(exc))
    if args.floor_model is not None:
        site = site.model_copy(update={"localization": args.floor_model})
    try:
        estimator = pipeline_estimator(args.model, args.threads)
    except PoseModelError as exc:
        return fail(str(exc))
    try:
        result = evaluate_perception(args.run, estimator, model_name=args.model.name, site=site)
    except PerceptionEvalError as exc:
        return fail(str(exc))
    print(json.dumps(result.to_json(), indent=2) if args.json else result.table())
    return EXIT_OK


def register_evaluate(commands: Any) -> None:
    from backend.domain.metrics import DEFAULT_TOLERANCES_S
    from sim.operator import DEFAULT_DELAY_S

    parser = commands.add_parser(
        "evaluate",
        help="run the real pipeline over a generated run and score its events against the truth",
        description=(
            "Run pose, tracking, localization, activity proposals and the activity classifier "
            "over DIR's videos (embedded, as fast as possible), register the workpieces from "
            "DIR/truth/facts.jsonl as an MES feed would, fold everything through the FSM and "
            "print the evaluate report against DIR/truth/events.jsonl, with the real-time "
            "factor and the latency as if the videos were read at real pace."
        ),
    )
    parser.add_argument("run", type=Path, metavar="DIR", help="a folder sim generate wrote")
    parser.add_argument(
        "--model",
        type=Path,
        default=Path("models/pose.onnx"),
        metavar="FILE",
        help="the ONNX pose model (default models/pose.onnx)",
    )
    parser.add_argument(
        "--activity-model",
        type=Path,
        default=Path("models/activity.onnx"),
        metavar="FILE",
        help="the ONNX activity classifier (default models/activity.onnx)",
    )
    parser.add_argument(
        "--carry-model",
        type=Path,
        metavar="FILE",
        help="run the carry witness with this ONNX carry classifier (models/carry.onnx)",
    )
    parser.add_argument(
        "--symmetries",
        default=format_symmetries(DEFAULT_SYMMETRIES),
        metavar="S[,S]",
        help="the classifier averages each clip with these turns of it: mirror, reverse, or "
        f"none (default {format_symmetries(DEFAULT_SYMMETRIES)})",
    )
    parser.add_argument(
        "--streaming",
        action="store_true",
        help="streaming recognition: classify open proposals and emit once confident and stable",
    )
    parser.add_argument(
        "--reach-ins-at-close",
        action="store_true",
        help="decide a reach-in when its crane drives off, not when it comes back in sight "
        "(the pipeline before reach-ins on return)",
    )
    parser.add_argument(
        "--stream-min-fixes",
        type=positive_int,
        default=8,
        metavar="N",
        help="streaming: classify an open proposal from N fixes on (default 8)",
    )
    parser.add_argument(
        "--stream-every",
        type=positive_int,
        default=2,
        metavar="K",
        help="streaming: every K fixes (default 2)",
    )
    parser.add_argument(
        "--stream-threshold",
        type=float,
        default=0.9,
        metavar="P",
        help="streaming: the fused probability a decision needs (default 0.9)",
    )
    parser.add_argument(
        "--stream-agree",
        type=positive_int,
        default=2,
        metavar="M",
        help="streaming: consecutive checks that must agree (default 2)",
    )
    parser.add_argument(
        "--threads",
        type=positive_int,
        default=1,
        metavar="N",
        help="ONNX Runtime threads per model (default 1)",
    )
    parser.add_argument(
        "--tolerances",
        type=_tolerances_argument,
        default=DEFAULT_TOLERANCES_S,
        metavar="S,S,...",
        help="time tolerances in seconds, comma-separated (default: 0 to 60 in steps of 1)",
    )
    parser.add_argument(
        "--no-corrections",
        action="store_true",
        help="fold the detected facts alone: no operator corrects a Fail (by default each is "
        "corrected from the truth, as the paper's validation did by hand)",
    )
    parser.add_argument(
        "--operator-delay",
        type=_seconds_argument,
        default=DEFAULT_DELAY_S,
        metavar="S",
        help=f"seconds from a Fail to the operator's correction (default {DEFAULT_DELAY_S:g})",
    )
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument(
        "--out",
        type=Path,
        metavar="FACTS.jsonl",
        help="also write the facts folded (MES registrations and detected primitives, with "
        "'recorded' at their decision instant) as JSONL, for forgetrace replay",
    )
    parser.add_argument(
        "--trace",
        type=Path,
        metavar="DIR",
        help="also write what the pipeline saw, for diagnosis: DIR/telemetry.jsonl (every crane "
        "position) and DIR/classifications.jsonl (every classified interval, per-view "
        "probabilities)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    parser.set_defaults(handler=run_evaluate)


def _seconds_argument(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of seconds: {text!r}") from None
    if not (value >= 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"seconds must be finite and >= 0, got {text!r}")
    return value


def _tolerances_argument(text: str) -> tuple[float, ...]:
    from backend.cli.evaluate import parse_tolerances

    return parse_tolerances(text)


def run_evaluate(args: argparse.Namespace) -> int:
    import json

    from backend.cli.common import UsageError
    from backend.cli.sim_evaluate import EvaluateRunError, evaluate_run
    from workers.clip_symmetries import parse_symmetries
    from workers.pipeline import StreamingSettings

    try:
        symmetries = parse_symmetries(args.symmetries)
    except ValueError as exc:
        return fail(f"--symmetries: {exc}")
    streaming = None
    if args.streaming:
        try:
            streaming = StreamingSettings(
                min_fixes=args.stream_min_fixes,
                every_fixes=args.stream_every,
                threshold=args.stream_threshold,
                agreeing_checks=args.stream_agree,
            )
        except ValueError as exc:
            return fail(f"--stream-*: {exc}")
    # refused now, not after the hours a 2-hour day's pipeline takes
    problem = _output_problem("--out", args.out, folder=False) or _output_problem(
        "--trace", args.trace, folder=True
    )
    if problem is not None:
        return fail(problem)
    try:
        result = evaluate_run(
            args.run,
            pose_model=args.model,
            activity_model=args.activity_model,
            symmetries=symmetries,
            carry_model=args.carry_model,
            streaming=streaming,
            reach_ins_on_return=not args.reach_ins_at_close,
            tolerances_s=args.tolerances,
            threads=args.threads,
            progress=None if args.quiet else _step_printer(),
            corrections=not args.no_corrections,
            operator_delay_s=args.operator_delay,
        )
    except (EvaluateRunError, UsageError) as exc:
        return fail(str(exc))
    if args.out is not None:
        try:
            result.write_facts(args.out)
        except OSError as exc:
            return fail(f"--out {args.out}: cannot write: {exc.strerror or exc}")
    if args.trace is not None:
        try:
            result.write_trace(args.trace)
        except OSError as exc:
            return fail(f"--trace {args.trace}: cannot write: {exc.strerror or exc}")
    print(json.dumps(result.to_json()) if args.json else result.table())
    return EXIT_OK


def _output_problem(option: str, path: Path | None, *, folder: bool) -> str | None:
    """Why ``path`` (a file, or a folder if ``folder``) cannot be written, or None. Missing
    folders above it are made when it is written."""
    if path is None:
        return None
    if path.exists() and path.is_dir() != folder:
        return f"{option} {path}: " + ("not a folder" if folder else "is a folder, not a file")
    above = path.parent
    while not above.exists():
        above = above.parent
    if not above.is_dir():
        return f"{option} {path}: cannot write: {above} is not a folder"
    if not os.access(above, os.W_OK):
        return f"{option} {path}: cannot write in {above}"
    return None


def _step_printer() -> Callable[[int, float], None]:
    def show(steps: int, shop_s: float) -> None:
        if steps % 600 == 0:
            print(f"sim evaluate: {shop_s / 60:.0f} min of shop time", file=sys.stderr, flush=True)

    return show


COMMANDS: tuple[Callable[[Any], None], ...] = (
    register_generate,
    register_preview,
    register_export,
    register_localize,
    register_evaluate,
)
"""Every ``forgetrace sim`` sub-command, in the order ``--help`` lists them."""


def register(subparsers: Any) -> None:
    """Add ``sim`` and its sub-commands to ``forgetrace``'s parser."""
    parser = subparsers.add_parser(
        "sim",
        help="the digital twin: generate runs with ground truth, preview them",
        description="The digital twin of the paper's forging shop.",
    )
    commands = parser.add_subparsers(dest="sim_command", required=True, metavar="SIM_COMMAND")
    for add in COMMANDS:
        add(commands)
