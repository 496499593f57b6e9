"""Facts to rows and back: the one place that knows how a fact is laid out in the tables.

A logged fact is stored as its canonical JSON: the interchange form (``fact.to_json()``) without
``recorded``, keys sorted, no spaces, so that the same fact is the same text on every engine and
a resend can be compared byte for byte. ``recorded`` lives in its own column (the store sets it
at commit) and is put back on read. Rows were validated when appended; reading validates again
(pydantic parses the JSON directly: about 200 000 facts/s on one core), so a row that no longer
fits the vocabulary fails loudly instead of folding garbage.

Telemetry rows are flat columns (a crane position is read back for trajectories by the
thousand); an ``id`` given on a ``CranePosition`` is not kept: telemetry is keyed by crane and
millisecond.
"""

from __future__ import annotations

import json
import typing
from collections.abc import Mapping
from datetime import datetime, timedelta
from typing import Any, NamedTuple

from pydantic import BaseModel, TypeAdapter, ValidationError

from backend.domain.events import BadEvent, CranePosition, Fact, parse_fact
from backend.domain.timestamps import EPOCH, from_ms, normalize, to_ms
from backend.store.errors import UnreadableEvent

FACT_CLASSES: tuple[type[BaseModel], ...] = typing.get_args(typing.get_args(Fact)[0])
"""The model classes of the recorded-fact vocabulary (the members of the ``Fact`` union)."""

_fact_adapter: TypeAdapter[Fact] = TypeAdapter(Fact)


class EncodedFact(NamedTuple):
    event_id: str
    type: str
    time_ms: int
    data: str


def canonical_json(content: Mapping[str, Any]) -> str:
    return json.dumps(content, sort_keys=True, separators=(",", ":"))


def as_fact(value: object) -> Fact:
    """A fact model as given, or a JSON object validated into one; else ``BadEvent``."""
    if isinstance(value, FACT_CLASSES):
        return typing.cast(Fact, value)
    if isinstance(value, Mapping):
        return parse_fact(dict(value))
    raise BadEvent(f"expected a recorded fact or a JSON object, got {type(value).__name__}")


def encode_fact(fact: Fact) -> EncodedFact:
    content = fact.to_json()
    content.pop("recorded", None)
    return EncodedFact(fact.event_id, fact.type, to_ms(fact.time), canonical_json(content))


def decode_fact(data: str, recorded_ms: int, position: int) -> Fact:
    try:
        fact = _fact_adapter.validate_json(data)
    except ValidationError as exc:
        message = f"the fact at position {position} no longer validates: {exc}"
        raise UnreadableEvent(message) from exc
    # The instance is new and not yet shared, so ``recorded`` is set in place rather than by
    # ``model_copy(update=...)``: that copy cost as much as the validation (reads went from
    # about 145 000 to 215 000 facts/s). The tests compare the result with ``model_copy``'s.
    fact.__dict__["recorded"] = from_ms(recorded_ms)
    fact.__pydantic_fields_set__.add("recorded")
    return fact


def encode_position(position: CranePosition) -> dict[str, Any]:
    return {
        "crane": position.crane,
        "time_ms": to_ms(position.time),
        "x": position.x,
        "y": position.y,
        "z": position.z,
        "region": position.region,
        "quality": position.quality,
        "cameras": None if position.cameras is None else json.dumps(list(position.cameras)),
        "residual_mm": position.residual_mm,
    }


def decode_position(row: Mapping[Any, Any]) -> CranePosition:
    fields: dict[str, Any] = {
        "crane": row["crane"],
        "time": from_ms(row["time_ms"]),
        "x": row["x"],
        "y": row["y"],
        "z": row["z"],
    }
    for name in ("region", "quality", "residual_mm"):
        if row[name] is not None:
            fields[name] = row[name]
    if row["cameras"] is not None:
        fields["cameras"] = tuple(json.loads(row["cameras"]))
    return CranePosition.model_validate(fields)


def time_bounds_ms(start: datetime | None, end: datetime | None) -> tuple[int | None, int | None]:
    """Inclusive millisecond bounds equivalent to ``start <= time <= end`` for stored times.

    Stored times are whole milliseconds, so a bound with a fraction of a millisecond rounds
    inwards: the start up, the end down. Naive bounds raise ``NaiveTimeError``.
    """
    start_ms = None
    if start is not None:
        whole, rest = divmod(normalize_offset(start) - EPOCH, _MILLISECOND)
        start_ms = whole + (1 if rest else 0)
    end_ms = None if end is None else to_ms(normalize_offset(end))
    return start_ms, end_ms


def normalize_offset(value: datetime) -> datetime:
    """``value`` unchanged if it is aware; a naive time raises (as ``normalize`` does)."""
    normalize(value)
    return value


_MILLISECOND = timedelta(milliseconds=1)
