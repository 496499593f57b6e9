"""Types of the API's query, header and command values that say exactly what they take.

Each is what its schema in the OpenAPI description promises, no more: Pydantic's lax parsing
would otherwise take ``?at=0.5`` as half a second after 1970 or ``"z": false`` as 0 mm, and a
client's mistake would pass as data (``tests/integration/test_api_schema.py``).
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BeforeValidator, Field

from backend.domain.events import DerivedType, FactType, Millimetres
from backend.domain.timestamps import YEAR_PATTERN, text_or_datetime, within_floor_range

Instant = Annotated[
    datetime,
    BeforeValidator(text_or_datetime),
    AfterValidator(within_floor_range),
    Field(json_schema_extra={"pattern": YEAR_PATTERN}),
]
"""An ISO 8601 date and time with offset, never a number, within the floor's range of times."""

StrictMillimetres = Annotated[Millimetres, Field(strict=True)]
"""A JSON number of millimetres: ``true`` or ``"3"`` are refused, not read as 1 or 3."""

EventType = Literal[FactType, DerivedType]
"""A recorded fact's or a derived event's type."""

LAST_POSITION = 2**63 - 1
"""The largest log position a store can hold (a signed 64-bit integer in SQL)."""


def _no_boolean(value: Any) -> Any:
    if isinstance(value, bool):
        raise ValueError(f"{str(value).lower()} is not a number")
    return value


JsonInteger = Annotated[int, BeforeValidator(_no_boolean)]
"""A JSON integer (``3`` or ``3.0``, as JSON Schema counts them); ``true`` is refused, not 1."""
