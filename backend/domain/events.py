"""The event vocabulary: recorded facts that go into the log, derived events that come out of it.

DESIGN.md principle 2: the log records what was observed or decided (activity primitives from
perception, registrations, dispatches, operator corrections, crane positions at boundary
crossings); the FSM projection derives the paper's events (Table 1: ``Grasp``, ``Release``,
``None``, ``Fail``, ``RecoverIdle``, ``RecoverHolding``, ``Incoming``, ``Outgoing``) from them.

Each model has exactly one JSON form: the interchange JSONL of DESIGN.md, with ``time`` as
ISO 8601 UTC milliseconds and coordinates ``x``, ``y``, ``z`` in millimetres. Fields that are
absent are omitted, never written as ``null``. Extensions to the contract (``id``, ``recorded``,
``by``, ``reason`` on derived events, telemetry quality fields) are optional, so files written by
other tools stay valid.
"""

from __future__ import annotations

import json
import uuid
from collections.abc import Iterator
from datetime import datetime
from typing import Annotated, Any, Literal, TypeAlias, get_args

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from backend.domain.timestamps import UtcTime, format_time

EntityId = Annotated[
    str,
    Field(
        min_length=1,
        max_length=64,
        pattern=r"^[A-Za-z0-9][A-Za-z0-9_.:\-]*$",
        description="Identifier of a crane or workpiece: letters, digits, '_', '.', ':', '-'.",
    ),
]
Millimetres = Annotated[float, Field(allow_inf_nan=False, description="Floorplan coordinate, mm.")]
Activity: TypeAlias = Literal["grasp", "release", "none"]

# Event ids of facts that carry none are derived from their content, so that a perception
# primitive sent twice (a retry after a timeout, a replayed spool) is the same event.
_FACT_ID_NAMESPACE = uuid.UUID("6f1b7d0e-93a4-4c55-9a38-0d9e1c3f2b71")


class _Model(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    def to_json(self) -> dict[str, Any]:
        """The interchange form: JSON-ready, absent fields omitted, ``type`` first."""
        data = self.model_dump(mode="json", exclude_none=True)
        kind = data.pop("type", None)
        return data if kind is None else {"type": kind, **data}

    def to_json_line(self) -> str:
        return json.dumps(self.to_json(), separators=(", ", ": "))


class _Fact(_Model):
    id: str | None = Field(
        default=None,
        max_length=64,
        description="Event id for idempotent appends; derived from the content when absent.",
    )
    time: UtcTime = Field(description="When it happened on the floor (t_act for primitives).")
    recorded: UtcTime | None = Field(
        default=None,
        description="When the fact was committed to the log (latency is measured from it).",
    )

    @property
    def event_id(self) -> str:
        """The id appends are keyed by: the given one, or a UUIDv5 of the canonical content."""
        if self.id is not None:
            return self.id
        content = self.model_dump(mode="json", exclude_none=True, exclude={"id", "recorded"})
        canonical = json.dumps(content, sort_keys=True, separators=(",", ":"))
        return str(uuid.uuid5(_FACT_ID_NAMESPACE, canonical))


def keyed_event_id(site: str, subject: str, kind: str, time: datetime) -> str:
    """A deterministic event id for the observation of ``kind`` about ``subject`` at ``time``.

    A UUIDv5 of (site, crane or workpiece, fact type, time to the millisecond): perception run
    twice over the same video names the same primitive the same way even if its confidence or
    coordinates differ in the last digit, so the store keeps one and refuses the other as an id
    reused for other content instead of logging the observation twice. Content-derived ids
    (``event_id`` without ``id``) hash a JSON object, these a JSON array: they never coincide.
    Raises ``NaiveTimeError`` for a time without an offset.
    """
    key = json.dumps([site, subject, kind, format_time(time)], separators=(",", ":"))
    return str(uuid.uuid5(_FACT_ID_NAMESPACE, key))


class ActivityObserved(_Fact):
    """A handling primitive recognised by perception (eq. 5): grasp, release or none at t_act."""

    type: Literal["ActivityObserved"] = "ActivityObserved"
    crane: EntityId
    activity: Activity = Field(description="The classifier's label for the stationary interval.")
    x: Millimetres
    y: Millimetres
    z: Millimetres
    confidence: float | None = Field(default=None, ge=0.0, le=1.0)


class WorkpieceRegistered(_Fact):
    """A workpiece entering the system at a known place (derives ``Incoming``)."""

    type: Literal["WorkpieceRegistered"] = "WorkpieceRegistered"
    workpiece: EntityId
    x: Millimetres
    y: Millimetres
    z: Millimetres | None = None
    by: str | None = Field(
        default=None, max_length=64, description="User or feed that registered it."
    )
    reason: str | None = Field(default=None, max_length=500, description="An operator's reason.")


class WorkpieceDispatched(_Fact):
    """A workpiece leaving the system (derives ``Outgoing``)."""

    type: Literal["WorkpieceDispatched"] = "WorkpieceDispatched"
    workpiece: EntityId
    by: str | None = Field(default=None, max_length=64)
    reason: str | None = Field(default=None, max_length=500, description="An operator's reason.")


class CraneFailed(_Fact):
    """A manual ``Fail``: an operator puts a crane into Error."""

    type: Literal["CraneFailed"] = "CraneFailed"
    crane: EntityId
    reason: str | None = Field(default=None, max_length=500)
    by: str | None = Field(default=None, max_length=64)


class CraneRecovered(_Fact):
    """An operator's recovery of a crane in Error, to Idle or to Holding a named workpiece."""

    type: Literal["CraneRecovered"] = "CraneRecovered"
    crane: EntityId
    to: Literal["idle", "holding"]
    workpiece: EntityId | None = Field(
        default=None, description="Required for 'holding': the workpiece the crane holds."
    )
    x: Millimetres | None = Field(default=None, description="Where an idle recovery puts it down.")
    y: Millimetres | None = None
    reason: str | None = Field(default=None, max_length=500)
    by: str | None = Field(default=None, max_length=64)

    def model_post_init(self, context: Any, /) -> None:
        if self.to == "holding" and self.workpiece is None:
            raise ValueError("a recovery to 'holding' must name the workpiece")
        if (self.x is None) != (self.y is None):
            raise ValueError("give both x and y of the put-down place, or neither")


class CranePosition(_Fact):
    """Telemetry: a crane's representative point at one time step (DESIGN.md principle 3)."""

    type: Literal["CranePosition"] = "CranePosition"
    crane: EntityId
    x: Millimetres
    y: Millimetres
    z: Millimetres
    region: str | None = Field(default=None, description="Region label at (x, y), if computed.")
    cameras: tuple[str, ...] | None = Field(default=None, description="Cameras that saw the crane.")
    residual_mm: float | None = Field(default=None, ge=0.0, description="Multi-view disagreement.")
    quality: Literal["multi_view", "single_view", "predicted"] | None = None


Fact: TypeAlias = Annotated[
    ActivityObserved
    | WorkpieceRegistered
    | WorkpieceDispatched
    | CraneFailed
    | CraneRecovered
    | CranePosition,
    Field(discriminator="type"),
]
FactType: TypeAlias = Literal[
    "ActivityObserved",
    "WorkpieceRegistered",
    "WorkpieceDispatched",
    "CraneFailed",
    "CraneRecovered",
    "CranePosition",
]
FACT_TYPES: tuple[str, ...] = get_args(FactType)
_fact_adapter: TypeAdapter[Fact] = TypeAdapter(Fact)


DerivedType: TypeAlias = Literal[
    "Grasp", "Release", "None", "Fail", "RecoverIdle", "RecoverHolding", "Incoming", "Outgoing"
]
DERIVED_TYPES: tuple[str, ...] = get_args(DerivedType)


class DerivedEvent(_Model):
    """An event of Table 1, as the projection derives it and as ground truth is written."""

    type: DerivedType
    time: UtcTime
    crane: EntityId | None = None
    workpiece: EntityId | None = None
    x: Millimetres | None = None
    y: Millimetres | None = None
    z: Millimetres | None = None
    recorded: UtcTime | None = Field(
        default=None, description="When the causing fact was committed."
    )
    reason: str | None = Field(
        default=None, description="Why a Fail happened, or an operator's reason."
    )


_derived_adapter: TypeAdapter[DerivedEvent] = TypeAdapter(DerivedEvent)


class BadEvent(ValueError):
    """A line or object that is not a valid event; the message names what is wrong."""


def _describe(exc: ValidationError, kind: str) -> str:
    parts = []
    for error in exc.errors():
        loc = error["loc"]
        if loc[:1] == (kind,):  # the discriminated union puts the type first; it is said already
            loc = loc[1:]
        where = ".".join(str(p) for p in loc)
        message = error["msg"].removeprefix("Value error, ")
        parts.append(f"{where}: {message}" if where else message)
    return "; ".join(parts)


def parse_fact(obj: Any) -> Fact:
    """Validate one recorded fact (a dict from JSON); raises ``BadEvent`` naming the problem."""
    if not isinstance(obj, dict):
        raise BadEvent(f"expected a JSON object, got {type(obj).__name__}")
    kind = obj.get("type")
    if kind not in FACT_TYPES:
        if kind in DERIVED_TYPES:
            raise BadEvent(f"'{kind}' is a derived event, not a recorded fact")
        raise BadEvent(f"unknown event type {kind!r}; expected one of {', '.join(FACT_TYPES)}")
    try:
        return _fact_adapter.validate_python(obj)
    except ValidationError as exc:
        raise BadEvent(f"{kind}: {_describe(exc, kind)}") from exc


def parse_derived(obj: Any) -> DerivedEvent:
    """Validate one derived event (ground truth, detections); raises ``BadEvent``."""
    if not isinstance(obj, dict):
        raise BadEvent(f"expected a JSON object, got {type(obj).__name__}")
    kind = obj.get("type")
    if kind not in DERIVED_TYPES:
        raise BadEvent(f"unknown event type {kind!r}; expected one of {', '.join(DERIVED_TYPES)}")
    try:
        return _derived_adapter.validate_python(obj)
    except ValidationError as exc:
        raise BadEvent(f"{kind}: {_describe(exc, kind)}") from exc


def fact_from_json(text: str) -> Fact:
    """Parse one JSON document holding a recorded fact."""
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise BadEvent(f"malformed JSON: {exc.msg} at column {exc.colno}") from exc
    return parse_fact(obj)


def iter_jsonl(lines: Iterator[str] | list[str]) -> Iterator[tuple[int, dict[str, Any]]]:
    """(line number, object) for each non-blank line; raises ``BadEvent`` naming the line."""
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as exc:
            raise BadEvent(
                f"line {number}: malformed JSON: {exc.msg} at column {exc.colno}"
            ) from exc
        if not isinstance(obj, dict):
            raise BadEvent(f"line {number}: expected a JSON object, got {type(obj).__name__}")
        yield number, obj
