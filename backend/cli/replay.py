"""``forgetrace replay FACTS.jsonl [--site SITE] [--at TIME] [--derived OUT.jsonl]``.

Folds a file of recorded facts through the FSM projection and prints the replay state (DESIGN.md
"Replay state") as JSON; ``--derived`` writes the derived events as JSONL. Facts are folded in
time order, ties in file order. A bad line exits with 2 and a message naming the file and line;
facts the FSM rejects (say, a recovery of a crane that is not in Error) are reported on stderr
and skipped, as the live projection skips them.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from backend.cli.common import UsageError, fail, read_jsonl, site_from_option, time_option
from backend.domain.events import parse_fact
from backend.domain.projection import fold, state_json


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "replay",
        help="fold a file of recorded facts and print the state",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    parser.add_argument("facts", type=Path, metavar="FACTS.jsonl")
    parser.add_argument("--site", help="site file (default: the paper's shop)")
    parser.add_argument("--at", metavar="TIME", help="state at this ISO 8601 instant")
    parser.add_argument("--derived", type=Path, metavar="OUT.jsonl", help="write derived events")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    try:
        site = site_from_option(args.site)
        at = time_option(args.at, "--at") if args.at else None
        lines = read_jsonl(args.facts, parse_fact)
    except UsageError as exc:
        return fail(str(exc))
    lines.sort(key=lambda item: item[1].time)
    line_of = {id(fact): number for number, fact in lines}
    result = fold((fact for _, fact in lines), site, until=at)
    for rejection in result.rejections:
        line = line_of[id(rejection.fact)]
        print(f"{args.facts}:{line}: rejected: {rejection.reason}", file=sys.stderr)
    if args.derived is not None:
        try:
            with args.derived.open("w", encoding="utf-8") as out:
                for event in result.derived:
                    out.write(event.to_json_line() + "\n")
        except OSError as exc:
            return fail(f"{args.derived}: cannot write: {exc.strerror}")
    json.dump(state_json(result.state, site, at), sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0
