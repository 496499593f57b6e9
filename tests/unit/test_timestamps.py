"""Instants on the floor: one text form (``YYYY-MM-DDTHH:MM:SS.mmmZ``), UTC, millisecond exact."""

from __future__ import annotations

import re
from datetime import UTC, datetime, timedelta, timezone

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import BaseModel, ValidationError

from backend.domain.timestamps import (
    EPOCH,
    NaiveTimeError,
    UtcTime,
    format_time,
    from_ms,
    normalize,
    parse_time,
    to_ms,
)

CANONICAL = re.compile(r"^\d{4}-\d{2}-\d{2}T\d{2}:\d{2}:\d{2}\.\d{3}Z$")
PLUS_TWO = timezone(timedelta(hours=2))
MINUS_SEVEN = timezone(timedelta(hours=-7))

fixed_offsets = st.builds(
    timezone,
    st.timedeltas(
        min_value=timedelta(hours=-23, minutes=-59), max_value=timedelta(hours=23, minutes=59)
    ),
)
# Bounded a day inside datetime's range, so that any offset still converts to UTC.
aware_datetimes = st.datetimes(
    min_value=datetime(1, 1, 2), max_value=datetime(9999, 12, 30), timezones=fixed_offsets
)


@pytest.mark.parametrize(
    ("value", "expected"),
    [
        (datetime(2024, 10, 1, 6, 12, 3, tzinfo=UTC), "2024-10-01T06:12:03.000Z"),
        (datetime(2024, 10, 1, 6, 12, 3, 123000, tzinfo=UTC), "2024-10-01T06:12:03.123Z"),
        (datetime(2024, 10, 1, 6, 12, 3, 999999, tzinfo=UTC), "2024-10-01T06:12:03.999Z"),
        (datetime(2024, 10, 1, 6, 12, 3, 999, tzinfo=UTC), "2024-10-01T06:12:03.000Z"),
        (datetime(2024, 10, 1, 8, 12, 3, tzinfo=PLUS_TWO), "2024-10-01T06:12:03.000Z"),
        (datetime(2024, 9, 30, 23, 30, tzinfo=MINUS_SEVEN), "2024-10-01T06:30:00.000Z"),
        (EPOCH, "1970-01-01T00:00:00.000Z"),
        (datetime(999, 1, 1, tzinfo=UTC), "0999-01-01T00:00:00.000Z"),
        (datetime(1, 1, 1, tzinfo=UTC), "0001-01-01T00:00:00.000Z"),
    ],
    ids=[
        "whole-second",
        "milliseconds",
        "microseconds-truncated-not-rounded",
        "sub-millisecond-truncated-to-zero",
        "positive-offset-to-utc",
        "negative-offset-crosses-midnight",
        "epoch",
        "three-digit-year-zero-padded",
        "year-one",
    ],
)
def test_format_time_writes_the_one_canonical_form(value: datetime, expected: str) -> None:
    assert format_time(value) == expected


def test_format_time_refuses_a_naive_time() -> None:
    with pytest.raises(NaiveTimeError, match="UTC offset"):
        format_time(datetime(2024, 10, 1, 6, 12, 3))


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("2024-10-01T06:12:03.000Z", datetime(2024, 10, 1, 6, 12, 3, tzinfo=UTC)),
        ("2024-10-01T06:12:03Z", datetime(2024, 10, 1, 6, 12, 3, tzinfo=UTC)),
        ("2024-10-01T06:12:03.5z", datetime(2024, 10, 1, 6, 12, 3, 500000, tzinfo=UTC)),
        ("2024-10-01T06:12:03.123456Z", datetime(2024, 10, 1, 6, 12, 3, 123000, tzinfo=UTC)),
        ("2024-10-01T08:12:03.250+02:00", datetime(2024, 10, 1, 6, 12, 3, 250000, tzinfo=UTC)),
        ("2024-09-30T23:30:00-07:00", datetime(2024, 10, 1, 6, 30, tzinfo=UTC)),
    ],
    ids=["canonical", "no-fraction", "lowercase-z", "microseconds", "plus-offset", "minus-offset"],
)
def test_parse_time_reads_iso_8601_with_an_offset_into_utc_ms(
    text: str, expected: datetime
) -> None:
    parsed = parse_time(text)
    assert parsed == expected
    assert parsed.tzinfo is UTC


@pytest.mark.parametrize(
    ("text", "error", "message"),
    [
        ("2024-10-01T06:12:03", NaiveTimeError, "UTC offset"),
        ("2024-10-01", NaiveTimeError, "UTC offset"),
        ("", ValueError, "not an ISO 8601 time: ''"),
        ("yesterday at six", ValueError, "not an ISO 8601 time"),
        ("2024-13-01T00:00:00Z", ValueError, "not an ISO 8601 time"),
    ],
    ids=["naive", "date-only", "empty", "prose", "month-13"],
)
def test_parse_time_refuses_what_is_not_an_instant(
    text: str, error: type[Exception], message: str
) -> None:
    with pytest.raises(error, match=re.escape(message)):
        parse_time(text)


def test_normalize_refuses_a_naive_time() -> None:
    with pytest.raises(NaiveTimeError):
        normalize(datetime(2024, 10, 1))


def test_normalize_converts_to_utc_and_truncates_to_milliseconds() -> None:
    value = datetime(2024, 10, 1, 8, 12, 3, 456789, tzinfo=PLUS_TWO)
    assert normalize(value) == datetime(2024, 10, 1, 6, 12, 3, 456000, tzinfo=UTC)
    assert normalize(value).tzinfo is UTC


@given(aware_datetimes)
def test_normalize_is_the_millisecond_at_or_before_the_instant(value: datetime) -> None:
    normal = normalize(value)
    assert normal.tzinfo is UTC
    assert normal.microsecond % 1000 == 0
    assert normal <= value < normal + timedelta(milliseconds=1)
    assert normalize(normal) == normal


@given(aware_datetimes)
def test_text_round_trip_is_exact_for_any_aware_time(value: datetime) -> None:
    text = format_time(value)
    assert CANONICAL.match(text), text
    assert parse_time(text) == normalize(value)
    assert format_time(parse_time(text)) == text


@pytest.mark.parametrize(
    ("value", "ms"),
    [
        (EPOCH, 0),
        (datetime(1970, 1, 1, 0, 0, 0, 1000, tzinfo=UTC), 1),
        (datetime(1970, 1, 1, 0, 0, 0, 1999, tzinfo=UTC), 1),
        (datetime(1969, 12, 31, 23, 59, 59, 999000, tzinfo=UTC), -1),
        (datetime(2024, 10, 1, 6, 12, 3, 123000, tzinfo=UTC), 1_727_763_123_123),
        (datetime(2024, 10, 1, 8, 12, 3, 123000, tzinfo=PLUS_TWO), 1_727_763_123_123),
    ],
    ids=["epoch", "one-ms", "floors-sub-ms", "before-epoch", "a-shift", "offset-same-instant"],
)
def test_to_ms_counts_milliseconds_since_the_unix_epoch(value: datetime, ms: int) -> None:
    assert to_ms(value) == ms


@given(st.integers(min_value=-(10**13), max_value=10**14))
def test_from_ms_inverts_to_ms(ms: int) -> None:
    value = from_ms(ms)
    assert value.tzinfo is UTC
    assert to_ms(value) == ms


@given(aware_datetimes)
def test_ms_round_trip_equals_normalize(value: datetime) -> None:
    assert from_ms(to_ms(value)) == normalize(value)


class _Stamped(BaseModel):
    at: UtcTime


def test_utc_time_field_normalizes_on_input_and_writes_canonical_json() -> None:
    stamped = _Stamped(at=datetime(2024, 10, 1, 8, 12, 3, 123999, tzinfo=PLUS_TWO))
    assert stamped.at == datetime(2024, 10, 1, 6, 12, 3, 123000, tzinfo=UTC)
    assert stamped.model_dump(mode="json") == {"at": "2024-10-01T06:12:03.123Z"}
    assert stamped.model_dump() == {"at": stamped.at}


@pytest.mark.parametrize(
    "value",
    [datetime(2024, 10, 1, 6, 12, 3), "2024-10-01T06:12:03", "2024-10-01T06:12:03.000"],
    ids=["naive-datetime", "naive-text", "naive-text-with-ms"],
)
def test_utc_time_field_refuses_naive_input(value: object) -> None:
    with pytest.raises(ValidationError, match="UTC offset"):
        _Stamped.model_validate({"at": value})


@pytest.mark.parametrize(
    "text", ["0001-01-01T00:00:00Z", "1969-12-31T23:59:59.999Z", "3000-01-01T00:00:00Z"]
)
def test_a_time_outside_the_floors_range_is_refused_and_named(text: str) -> None:
    # a fact at year 1 once made every later command answer 500 (a millisecond before it
    # overflowed): such a time is refused where it comes in
    with pytest.raises(ValidationError, match="outside the times forgetrace takes"):
        _Stamped.model_validate({"at": text})


def test_the_floors_range_takes_its_first_and_last_millisecond() -> None:
    assert _Stamped.model_validate({"at": "1970-01-01T00:00:00Z"}).at == EPOCH
    last = _Stamped.model_validate({"at": "2999-12-31T23:59:59.999Z"}).at
    assert last == datetime(3000, 1, 1, tzinfo=UTC) - timedelta(milliseconds=1)
    # the year as written counts (the OpenAPI pattern states it): this one is 1969 in UTC
    assert _Stamped.model_validate({"at": "1970-01-01T00:30:00+01:00"}).at.year == 1969
