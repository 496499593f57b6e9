"""Helpers shared by sub-commands: reading JSONL event files with errors that name file and line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import TypeVar

from backend.domain.events import BadEvent, iter_jsonl
from backend.domain.site import Site, SiteError
from backend.domain.timestamps import parse_time
from backend.sites import default_site, load_site

T = TypeVar("T")


def positive_int(text: str) -> int:
    """An argparse type: a whole number of at least 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1: {text!r}")
    return value


class UsageError(Exception):
    """A bad argument or input file; the message is printed and the command exits with 2."""


def read_jsonl(path: Path, parse: Callable[[object], T]) -> list[tuple[int, T]]:
    """(line number, parsed object) for each line of ``path``; ``UsageError`` names file:line."""
    try:
        with path.open(encoding="utf-8") as handle:
            lines = handle.readlines()
    except FileNotFoundError as exc:
        raise UsageError(f"{path}: no such file") from exc
    except UnicodeDecodeError as exc:
        raise UsageError(f"{path}: not UTF-8 text ({exc.reason})") from exc
    except OSError as exc:
        raise UsageError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    parsed: list[tuple[int, T]] = []
    try:
        for number, obj in iter_jsonl(lines):
            try:
                parsed.append((number, parse(obj)))
            except BadEvent as exc:
                raise BadEvent(f"line {number}: {exc}") from exc
    except BadEvent as exc:
        raise UsageError(f"{path}: {exc}") from exc
    return parsed


def site_from_option(path: str | None) -> Site:
    if path is None:
        return default_site()
    try:
        return load_site(path)
    except SiteError as exc:
        raise UsageError(str(exc)) from exc


def time_option(text: str, option: str) -> datetime:
    try:
        return parse_time(text)
    except ValueError as exc:
        raise UsageError(f"{option}: {exc}") from exc


def train_log(message: str) -> None:
    """A ``forgetrace train`` progress line, on stderr at once (training runs for minutes)."""
    print(f"forgetrace train: {message}", file=sys.stderr, flush=True)


def fail(message: str) -> int:
    print(f"forgetrace: {message}", file=sys.stderr)
    return 2
