"""Reporting periods: shifts and days on a local clock, clipped to the window asked about."""

from __future__ import annotations

from datetime import UTC, datetime, time

import pytest

from backend.domain.periods import PeriodError, parse_shifts, parse_zone, periods

SEOUL = parse_zone("Asia/Seoul")
BERLIN = parse_zone("Europe/Berlin")


def utc(day: int, hour: int, month: int = 10) -> datetime:
    return datetime(2024, month, day, hour, tzinfo=UTC)


def test_three_shifts_in_seoul_over_one_utc_day_clip_the_first_and_last() -> None:
    pattern = parse_shifts("06:00,14:00,22:00", SEOUL)

    found = periods(utc(1, 0), utc(2, 0), "shift", pattern=pattern)

    assert [(p.label, p.start, p.end) for p in found] == [
        ("2024-10-01 06:00-14:00", utc(1, 0), utc(1, 5)),  # 09:00 local: started before
        ("2024-10-01 14:00-22:00", utc(1, 5), utc(1, 13)),
        ("2024-10-01 22:00-06:00", utc(1, 13), utc(1, 21)),  # the night belongs to its start
        ("2024-10-02 06:00-14:00", utc(1, 21), utc(2, 0)),
    ]
    assert sum(p.length_s for p in found) == 24 * 3600


def test_named_shifts_are_sorted_by_start_and_keep_their_names() -> None:
    pattern = parse_shifts("night=22:00, early=06:00,late=14:00", SEOUL)

    assert [(s.name, s.start) for s in pattern.shifts] == [
        ("early", time(6)),
        ("late", time(14)),
        ("night", time(22)),
    ]


def test_a_day_across_the_end_of_summer_time_is_25_hours() -> None:
    found = periods(utc(26, 22), utc(27, 23), "day", zone=BERLIN)

    assert [(p.label, p.length_s / 3600) for p in found] == [("2024-10-27", 25.0)]


def test_the_range_is_the_window_itself() -> None:
    (found,) = periods(utc(1, 0), utc(3, 0), "range")

    assert (found.start, found.end, found.label) == (utc(1, 0), utc(3, 0), "range")


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("", "empty shift"),
        ("06:00,,14:00", "empty shift"),
        ("6:00", "not a 24-hour time"),
        ("24:00", "not a 24-hour time"),
        ("06:00,06:00", "same time"),
        ("a=06:00,a=14:00", "same name"),
        ("=1+2=06:00", "shift name"),
    ],
)
def test_bad_shift_patterns_say_what_is_wrong(text: str, problem: str) -> None:
    with pytest.raises(PeriodError, match=problem):
        parse_shifts(text, SEOUL)


def test_an_unknown_time_zone_is_refused() -> None:
    with pytest.raises(PeriodError, match="unknown time zone"):
        parse_zone("Mars/Olympus_Mons")


def test_an_empty_window_is_refused() -> None:
    with pytest.raises(PeriodError, match="empty"):
        periods(utc(1, 0), utc(1, 0), "range")
