"""``forgetrace``: the one command-line entry point (DESIGN.md, 'Command line contracts').

Each sub-command lives in its own module under ``backend.cli`` and exposes
``register(subparsers)``, which adds its parser and sets ``handler`` to a function taking the
parsed arguments and returning the exit code. Modules are imported lazily by name so that a
sub-command's heavy dependencies load only when it runs.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

SUBCOMMAND_MODULES = (
    "replay",
    "evaluate",
    "db",
    "demo",
    "serve",
    "users",
    "calibrate",
    "sim",
    "train",
    "ingest",
    "worker",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="forgetrace",
        description="Track hot workpieces through a forging shop by watching its cranes.",
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in SUBCOMMAND_MODULES:
        module = importlib.import_module(f"backend.cli.{name}")
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    code: int = args.handler(args)
    return code


if __name__ == "__main__":
    sys.exit(main())
