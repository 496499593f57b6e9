"""Request and response models of the command API (``backend.api.commands``).

Requests forbid unknown fields: a typo in a command is an error, never a silently ignored
field. Every command carries a non-empty ``reason`` (recorded with the fact, DESIGN.md principle
1: corrections name who made them and why) and ``based_on``, the log position of the state the
operator was looking at (``GET /api/state`` returns it as ``position``).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StringConstraints

from backend.api.query_types import LAST_POSITION, JsonInteger
from backend.api.query_types import StrictMillimetres as Millimetres
from backend.domain.events import EntityId

Reason = Annotated[
    str,
    StringConstraints(strip_whitespace=True, min_length=1, max_length=500),
    Field(description="Why: required, recorded with the fact and shown in its history."),
]
BasedOn = Annotated[
    JsonInteger,
    Field(
        ge=0,
        le=LAST_POSITION,
        description=(
            "The log position of the state the command was decided on (`position` of "
            "`GET /api/state`). If a fact appended since changed what the command relies on, "
            "it is refused with 409 and the changes."
        ),
    ),
]


class _Command(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    reason: Reason
    based_on: BasedOn


class RegisterCommand(_Command):
    """A workpiece entering the shop at a place on the floor (derives ``Incoming``)."""

    workpiece: EntityId
    x: Millimetres
    y: Millimetres
    z: Millimetres | None = None


class DispatchCommand(_Command):
    """A workpiece leaving the shop (derives ``Outgoing``)."""

    workpiece: EntityId


class FailCommand(_Command):
    """Put a crane into Error by hand (derives ``Fail``)."""

    crane: EntityId


class RecoverIdleCommand(_Command):
    """Recover a crane in Error to Idle; a workpiece it held is put down at (x, y), or, without
    them, at its last valid coordinates (derives ``RecoverIdle``)."""

    crane: EntityId
    to: Literal["idle"]
    x: Millimetres | None = Field(default=None, description="Where the held workpiece is put.")
    y: Millimetres | None = Field(default=None, description="Give both x and y, or neither.")


class RecoverHoldingCommand(_Command):
    """Recover a crane in Error to Holding the named workpiece (derives ``RecoverHolding``)."""

    crane: EntityId
    to: Literal["holding"]
    workpiece: EntityId


RecoverCommand = Annotated[RecoverIdleCommand | RecoverHoldingCommand, Field(discriminator="to")]


class CommandRecorded(BaseModel):
    """201: the command's fact as logged, where, and what the projection derives from it."""

    position: int = Field(description="The fact's position in the log: the new `based_on`.")
    fact: dict[str, Any] = Field(description="The recorded fact in its interchange JSON form.")
    derived: list[dict[str, Any]] = Field(description="The derived events (DESIGN.md form).")


class Change(BaseModel):
    """A fact appended after ``based_on`` that changed what a command relied on."""

    position: int
    fact: dict[str, Any] = Field(description="The recorded fact in its interchange JSON form.")
    derived: list[dict[str, Any]] = Field(description="Its derived events that touch the command.")


class CommandConflict(BaseModel):
    """409: the command does not fit the state (``refused``) or the state it was based on has
    changed (``stale``). Decide again on the state at ``position``."""

    detail: str
    conflict: Literal["stale", "refused"]
    position: int = Field(description="The log position of the state the command was checked on.")
    changes: list[Change] = Field(
        default_factory=list, description="For `stale`: what changed since `based_on`."
    )


class SuggestionView(BaseModel):
    rank: int = Field(description="1 is the most plausible correction.")
    hypothesis: str = Field(description="What the suggestion assumes happened.")
    summary: str
    score: float = Field(description="Its share of the plausibility; the list's sum to 1.")
    evidence: list[str]
    distance_mm: float | None = None
    confidence: float | None = Field(
        default=None, description="The classifier's confidence in the primitive concerned."
    )
    recover: RecoverCommand = Field(
        description="A ready `POST /api/commands/recover` body: submit it as is to accept it."
    )


class Suggestions(BaseModel):
    """Ranked corrections for a crane in Error (empty for a crane that is not)."""

    crane: str
    state: Literal["Idle", "Holding", "Error"]
    error: str | None = Field(description="Why the crane is in Error.")
    position: int = Field(description="The log position the suggestions were made on.")
    suggestions: list[SuggestionView]
