"""Response models of the REST API: they make the OpenAPI schema say what each answer holds."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field


class Health(BaseModel):
    status: Literal["ok"]
    store: str = Field(description="Store engine: sqlite or postgresql.")
    head: int = Field(description="Last position in the event log.")
    folded: int = Field(description="Last position the live projection has folded.")


class CraneView(BaseModel):
    state: Literal["Idle", "Holding", "Error"]
    workpiece: str | None
    x: float | None
    y: float | None
    z: float | None


class WorkpieceView(BaseModel):
    state: Literal["Placed", "Carried", "Terminated"]
    crane: str | None
    x: float
    y: float
    z: float
    region: str | None


class StateView(BaseModel):
    """DESIGN.md's "Replay state", plus whether it is the live state or a past instant."""

    at: str | None
    live: bool
    cranes: dict[str, CraneView]
    workpieces: dict[str, WorkpieceView]


class LoggedFact(BaseModel):
    position: int
    fact: dict[str, Any] = Field(description="The recorded fact in its interchange JSON form.")


class EventPage(BaseModel):
    events: list[LoggedFact]
    next_after: int = Field(description="Pass as `after` to read the next page.")
    head: int
