"""A twin run's MES feed: the facts of ``truth/facts.jsonl`` that perception does not produce.

A plant's MES (or an operator at a terminal) registers each workpiece when it arrives and
dispatches it when it leaves; the twin writes those facts beside the true primitives. Whatever
replays a run through the real pipeline (``forgetrace sim evaluate``, ``make demo``) takes this
feed from the truth and perception's own facts from the videos, never the true ones.
"""

from __future__ import annotations

from pathlib import Path

from backend.domain.events import BadEvent, Fact, iter_jsonl, parse_fact

PERCEIVED = frozenset({"ActivityObserved", "CranePosition"})
"""Fact types perception produces: never taken from the truth."""


class FeedError(RuntimeError):
    """A facts file that cannot be read; the message names the file and the line."""


def mes_facts(path: Path) -> list[Fact]:
    """The facts of ``path`` an MES feed or an operator would send, without ``recorded``
    (latency is not measured on them), in the file's order."""
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError as exc:
        raise FeedError(f"{path}: no such file (the run's recorded facts)") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise FeedError(f"{path}: cannot read: {exc}") from exc
    feed = []
    try:
        for number, obj in iter_jsonl(lines):
            try:
                fact = parse_fact(obj)
            except BadEvent as exc:
                raise BadEvent(f"line {number}: {exc}") from exc
            if fact.type not in PERCEIVED:
                feed.append(fact.model_copy(update={"recorded": None}))
    except BadEvent as exc:
        raise FeedError(f"{path}: {exc}") from exc
    return feed
