"""A writer in another process, for the cross-process tests.

    python -m tests.integration.store.appender URL WORKPIECE [--expected N] [--poll S]

It opens the store, prints ``ready``, waits for a line on stdin (so the test decides when all
writers go), appends one registration of WORKPIECE and prints the outcome as one JSON line:
``{"position": P}`` or ``{"conflict": ACTUAL}``.
"""

from __future__ import annotations

import argparse
import json
import sys

from backend.store import ConcurrencyConflict, open_store
from tests.integration.store.builders import registered


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("url")
    parser.add_argument("workpiece")
    parser.add_argument("--expected", type=int, default=None)
    args = parser.parse_args()
    with open_store(args.url) as store:
        store.head()  # connected and schema checked before we say ready
        print("ready", flush=True)
        sys.stdin.readline()
        try:
            result = store.append([registered(args.workpiece)], expected_position=args.expected)
        except ConcurrencyConflict as conflict:
            print(json.dumps({"conflict": conflict.actual}), flush=True)
        else:
            print(json.dumps({"position": result.positions[0]}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
