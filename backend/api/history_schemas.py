"""Response models of the history endpoints (``backend.api.history``).

Intervals are written ``from`` / ``to`` (ISO 8601 UTC), ``to`` null while still open, with
``duration_s`` null then too: the log has no clock, and "until now" is the reader's to add.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

from backend.api.schemas import LoggedFact, WorkpieceView


class TrajectoryPoint(BaseModel):
    time: str
    x: float = Field(description="mm")
    y: float = Field(description="mm")
    z: float = Field(description="mm")
    quality: Literal["multi_view", "single_view", "predicted"] | None = Field(
        description="How the position was measured, where the worker said."
    )
    region: str | None = Field(description="The site region at (x, y), if any.")


class ResidenceView(BaseModel):
    region: str | None = Field(description="Where it rested (null: outside every region).")
    x: float | None
    y: float | None
    from_: str = Field(alias="from", description="When it was put down.")
    to: str | None = Field(description="When it was taken up or out; null: it still rests.")
    duration_s: float | None
    began_by: str = Field(description="Incoming, Release or RecoverIdle.")
    ended_by: str | None = Field(description="Grasp, RecoverHolding or Outgoing.")


class CarryView(BaseModel):
    crane: str
    from_: str = Field(alias="from", description="When the crane took it up.")
    to: str | None = Field(description="When it was put down; null: it is still carried.")
    duration_s: float | None
    began_by: str = Field(description="Grasp or RecoverHolding.")
    ended_by: str | None = Field(description="Release, RecoverIdle or Outgoing.")
    total_points: int = Field(description="Telemetry points of the carry before downsampling.")
    trajectory: list[TrajectoryPoint]


class WorkpieceHistory(BaseModel):
    """Everything the log says about one workpiece, as of ``position``."""

    workpiece: str
    position: int = Field(description="The last log position this history folds.")
    current: WorkpieceView
    events: list[LoggedFact] = Field(
        description="Every fact concerning it (naming it, or deriving an event that does), in "
        "fold order, with the events it derives."
    )
    residences: list[ResidenceView]
    carries: list[CarryView]


class CraneTrajectory(BaseModel):
    crane: str
    since: str | None
    until: str | None
    total_points: int = Field(description="Telemetry points in the range before downsampling.")
    points: list[TrajectoryPoint]
