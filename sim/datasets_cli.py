"""``forgetrace sim export RUN... --format yolo-pose|activity-clips --out OUT``: training data.

The command-line edge of ``sim.datasets``: ``add_export_arguments(parser)`` adds the options
(and sets ``handler``, as every ``forgetrace`` sub-command does), ``export_command(args)`` runs
the exporter and prints its summary (counts per split and class) as JSON on stdout. Exit codes:
0 on success, 2 for a run that cannot be read, a bad option or an output that exists (the
message, on stderr, names the file).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from backend.cli.common import fail
from sim.datasets import DatasetError, RunSplit, export_activity_clips, export_yolo_pose

FORMATS = ("yolo-pose", "activity-clips")


def add_export_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``forgetrace sim export``."""
    parser.add_argument("runs", nargs="+", type=Path, metavar="RUN", help="generated run folders")
    parser.add_argument("--format", required=True, choices=FORMATS, help="dataset format")
    parser.add_argument("--out", required=True, type=Path, metavar="OUT", help="dataset folder")
    parser.add_argument(
        "--val-fraction",
        type=float,
        default=0.2,
        metavar="F",
        help="share of the runs (whole runs) held out for validation (default 0.2)",
    )
    parser.add_argument(
        "--val-run",
        action="append",
        metavar="NAME",
        help="a run (by folder name) to hold out for validation; repeat; overrides the fraction",
    )
    parser.add_argument("--overwrite", action="store_true", help="replace a dataset already in OUT")
    pose = parser.add_argument_group("yolo-pose")
    pose.add_argument(
        "--every-nth", type=int, default=1, metavar="N", help="keep every N-th frame (default 1)"
    )
    pose.add_argument(
        "--include-dropped",
        action="store_true",
        help="keep dropped (black) frames as background images with empty labels",
    )
    pose.add_argument(
        "--image-format", choices=("jpg", "png"), default="jpg", help="image files (default jpg)"
    )
    clips = parser.add_argument_group("activity-clips")
    clips.add_argument(
        "--clip-frames", type=int, default=16, metavar="T", help="frames per clip (default 16)"
    )
    clips.add_argument(
        "--size", type=int, default=112, metavar="PX", help="clip frame side (default 112)"
    )
    clips.add_argument(
        "--margin",
        type=float,
        default=0.25,
        help="crop margin around the crane's box, as a share of its size (default 0.25)",
    )
    parser.set_defaults(handler=export_command)


def export_command(args: argparse.Namespace) -> int:
    """Run the export ``args`` asks for; prints the summary; returns the exit code."""
    split = RunSplit(args.val_fraction, tuple(args.val_run) if args.val_run else None)
    try:
        if args.format == "yolo-pose":
            summary = export_yolo_pose(
                args.runs,
                args.out,
                split,
                every_nth=args.every_nth,
                include_dropped=args.include_dropped,
                image_format=args.image_format,
                overwrite=args.overwrite,
            ).to_json()
        else:
            summary = export_activity_clips(
                args.runs,
                args.out,
                split,
                clip_frames=args.clip_frames,
                size=args.size,
                margin=args.margin,
                overwrite=args.overwrite,
            ).to_json()
    except DatasetError as exc:
        return fail(str(exc))
    print(json.dumps(summary, indent=2))
    return 0
