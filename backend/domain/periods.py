"""Reporting periods: shifts, days and arbitrary ranges, cut on the shop's local wall clock.

A shop plans in local time ("the early shift starts at 06:00"), the log keeps UTC. A
``ShiftPattern`` is a list of shift start times on the local clock of an IANA time zone; shift
*i* runs from its start to the next shift's start, the last one wrapping past midnight to the
first of the next day, so the shifts tile every day with no gap. A day runs from local midnight
to local midnight (23 or 25 hours across a daylight-saving change, as the plant lives it).

``periods`` cuts a window ``[since, until]`` into those periods, clipped to the window: the
first and last may be partial. Pure: no clock, no I/O; the zone database is the stdlib's.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from datetime import UTC, date, datetime, time, timedelta
from itertools import pairwise
from typing import Literal, TypeAlias
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

PeriodKind: TypeAlias = Literal["shift", "day", "range"]
PERIOD_KINDS: tuple[PeriodKind, ...] = ("shift", "day", "range")
DEFAULT_SHIFTS = "06:00,14:00,22:00"
"""Three eight-hour shifts: the pattern most forging plants run when none is given."""

_SHIFT_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9 _\-]{0,31}$")
_CLOCK = re.compile(r"^([01]\d|2[0-3]):([0-5]\d)$")


class PeriodError(ValueError):
    """A shift pattern or time zone that cannot be used; the message says what is wrong."""


@dataclass(frozen=True, slots=True)
class Shift:
    name: str
    start: time
    """Local wall-clock start."""


@dataclass(frozen=True, slots=True)
class ShiftPattern:
    zone: ZoneInfo
    shifts: tuple[Shift, ...]
    """Sorted by start time; at least one."""


@dataclass(frozen=True, slots=True)
class Period:
    """One reporting period, clipped to the window asked about."""

    kind: PeriodKind
    label: str
    """``2024-10-01``, ``2024-10-01 early`` or ``range``: the local date the period starts."""
    start: datetime
    end: datetime
    shift: str | None = None
    """The shift's name, for ``shift`` periods."""

    @property
    def length_s(self) -> float:
        return (self.end - self.start).total_seconds()


def parse_zone(name: str) -> ZoneInfo:
    """An IANA time zone (``Europe/Berlin``, ``Asia/Seoul``, ``UTC``)."""
    try:
        return ZoneInfo(name)
    except (ZoneInfoNotFoundError, ValueError) as exc:
        raise PeriodError(
            f"unknown time zone {name!r}: give an IANA name, e.g. 'Asia/Seoul'"
        ) from exc


def parse_shifts(text: str, zone: ZoneInfo) -> ShiftPattern:
    """``06:00,14:00,22:00`` or ``early=06:00,late=14:00,night=22:00``.

    Unnamed shifts are named by their span (``06:00-14:00``). Starts must differ; names too.
    """
    shifts: list[Shift] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            raise PeriodError(f"empty shift in {text!r}: separate start times by single commas")
        name, _, clock = part.rpartition("=")
        name = name.strip()
        match = _CLOCK.match(clock.strip())
        if match is None:
            raise PeriodError(f"shift start {clock.strip()!r} is not a 24-hour time HH:MM")
        if name and not _SHIFT_NAME.match(name):
            raise PeriodError(
                f"shift name {name!r}: up to 32 letters, digits, spaces, '_' or '-', "
                "starting with a letter or digit"
            )
        shifts.append(Shift(name, time(int(match.group(1)), int(match.group(2)))))
    shifts.sort(key=lambda shift: shift.start)
    starts = [shift.start for shift in shifts]
    if len(set(starts)) != len(starts):
        raise PeriodError(f"two shifts start at the same time in {text!r}")
    named: list[Shift] = []
    for index, shift in enumerate(shifts):
        following = shifts[(index + 1) % len(shifts)].start
        name = shift.name or f"{shift.start:%H:%M}-{following:%H:%M}"
        named.append(Shift(name, shift.start))
    names = [shift.name for shift in named]
    if len(set(names)) != len(names):
        raise PeriodError(f"two shifts have the same name in {text!r}")
    return ShiftPattern(zone, tuple(named))


def periods(
    since: datetime,
    until: datetime,
    kind: PeriodKind,
    zone: ZoneInfo | None = None,
    pattern: ShiftPattern | None = None,
) -> list[Period]:
    """The periods of ``kind`` that overlap ``[since, until]``, clipped to it, in time order.

    ``day`` cuts at local midnight in ``zone`` (default UTC); ``shift`` at the starts of
    ``pattern`` (its own zone); ``range`` is the window itself.
    """
    if until <= since:
        raise PeriodError("the window is empty: 'until' must be after 'since'")
    if kind == "range":
        return [Period("range", "range", since, until)]
    if kind == "day":
        local = zone or ZoneInfo("UTC")
        starts = [(d, "", _local(d, time(0), local)) for d in _dates(since, until, local)]
    else:
        if pattern is None:
            raise PeriodError("periods by shift need a shift pattern")
        starts = [
            (d, shift.name, _local(d, shift.start, pattern.zone))
            for d in _dates(since, until, pattern.zone)
            for shift in pattern.shifts
        ]
    starts.sort(key=lambda item: item[2])
    found: list[Period] = []
    for (day, name, start), (_, _, end) in pairwise(starts):
        clipped_start, clipped_end = max(start, since), min(end, until)
        if clipped_end <= clipped_start:
            continue
        label = day.isoformat() if kind == "day" else f"{day.isoformat()} {name}"
        found.append(
            Period(kind, label, clipped_start, clipped_end, shift=name if kind == "shift" else None)
        )
    return found


def _dates(since: datetime, until: datetime, zone: ZoneInfo) -> list[date]:
    # One local day either side: a period that starts the day before the window (a night
    # shift) or ends the day after it must have both its boundaries in the list.
    first = since.astimezone(zone).date() - timedelta(days=1)
    last = until.astimezone(zone).date() + timedelta(days=1)
    return [first + timedelta(days=n) for n in range((last - first).days + 1)]


def _local(day: date, clock: time, zone: ZoneInfo) -> datetime:
    # A wall time skipped by a daylight-saving jump maps to the instant just after it
    # (fold=0 rule), so the shift still starts, an hour short or long.
    return datetime.combine(day, clock, tzinfo=zone).astimezone(UTC)
