"""Instants on the shop floor: ISO 8601 UTC with milliseconds, as every interchange file has them.

Times are kept as timezone-aware ``datetime`` in UTC, truncated to whole milliseconds so that a
value written to JSON and read back is the same value (replay must be exact). Naive times are
refused: a camera clock without an offset is a bug to surface, not a guess to make.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Annotated

from pydantic import AfterValidator, BeforeValidator, Field, PlainSerializer

EPOCH = datetime(1970, 1, 1, tzinfo=UTC)


class NaiveTimeError(ValueError):
    """A time without a UTC offset."""


def normalize(value: datetime) -> datetime:
    """The same instant in UTC, truncated to milliseconds; refuses naive datetimes."""
    if value.tzinfo is None or value.utcoffset() is None:
        raise NaiveTimeError("time must carry a UTC offset, e.g. '2024-10-01T06:12:03.000Z'")
    value = value.astimezone(UTC)
    return value.replace(microsecond=value.microsecond - value.microsecond % 1000)


def format_time(value: datetime) -> str:
    """``2024-10-01T06:12:03.000Z``: the one textual form of an instant in forgetrace."""
    utc = normalize(value).replace(tzinfo=None)
    return utc.isoformat(timespec="milliseconds") + "Z"


def parse_time(text: str) -> datetime:
    """Parse an ISO 8601 instant with an offset (``Z`` or ``+hh:mm``)."""
    try:
        parsed = datetime.fromisoformat(text.replace("z", "Z"))
    except ValueError as exc:
        raise ValueError(f"not an ISO 8601 time: {text!r}") from exc
    return normalize(parsed)


def to_ms(value: datetime) -> int:
    """Milliseconds since the Unix epoch (the store's sortable, engine-neutral column)."""
    return (value - EPOCH) // timedelta(milliseconds=1)


def from_ms(ms: int) -> datetime:
    return EPOCH + timedelta(milliseconds=ms)


def text_or_datetime(value: object) -> object:
    """``value`` unless it is a number or a string that is one (a query's ``?at=0.5``):
    pydantic would read it as Unix time, guessing seconds or milliseconds from its size; a
    number for a time is wrong, not ambiguous."""
    if isinstance(value, (int, float)) or (isinstance(value, str) and _is_number(value)):
        raise ValueError(
            f"time must be an ISO 8601 string with offset, e.g. '2024-10-01T06:12:03.000Z'; "
            f"{value!r} is a number: give an ISO 8601 instant, not Unix time"
        )
    return value


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


FIRST_YEAR, LAST_YEAR = 1970, 2999
"""Floor times are written with a year in [FIRST_YEAR, LAST_YEAR]: a year-1 or year-9999 time
is a client's mistake, and the arithmetic around instants (a millisecond before, a day after)
must never overflow. The year as written, so that the OpenAPI pattern can state the rule."""
YEAR_PATTERN = r"^(19[7-9][0-9]|2[0-9]{3})-"


def within_floor_range(value: datetime) -> datetime:
    """``value`` if its year as written is in [FIRST_YEAR, LAST_YEAR], else a ValueError that
    says so (naive: the ``NaiveTimeError`` of ``normalize``)."""
    if value.tzinfo is None or value.utcoffset() is None:
        normalize(value)
    if not FIRST_YEAR <= value.year <= LAST_YEAR:
        raise ValueError(
            f"{value.isoformat()} is outside the times forgetrace takes "
            f"(years {FIRST_YEAR} to {LAST_YEAR})"
        )
    return value


UtcTime = Annotated[
    datetime,
    BeforeValidator(text_or_datetime),
    AfterValidator(within_floor_range),  # on the year as written: before normalize
    AfterValidator(normalize),
    Field(json_schema_extra={"pattern": YEAR_PATTERN}),
    PlainSerializer(format_time, return_type=str, when_used="json"),
]
"""A pydantic field type: aware, UTC, millisecond precision, serialised as ``...sssZ``."""
