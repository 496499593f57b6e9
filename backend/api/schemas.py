"""Response models of the REST API: they make the OpenAPI schema say what each answer holds."""

from __future__ import annotations

from datetime import datetime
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
    since: str | None = Field(
        default=None,
        description="When it entered its state (`GET /api/state` only: the map's resting time).",
    )


class WorkpieceView(BaseModel):
    state: Literal["Placed", "Carried", "Terminated"]
    crane: str | None
    x: float
    y: float
    z: float
    region: str | None
    since: str | None = Field(
        default=None,
        description="When it entered its state: for a Placed one, since when it rests there "
        "(`GET /api/state` only).",
    )


class StateView(BaseModel):
    """DESIGN.md's "Replay state", plus whether it is the live state or a past instant."""

    at: str | None
    live: bool
    position: int = Field(
        description="The last log position folded into this state: a command's `based_on`."
    )
    cranes: dict[str, CraneView]
    workpieces: dict[str, WorkpieceView]


class LoggedFact(BaseModel):
    position: int
    event_id: str = Field(
        description="The fact's id (its own, or the one derived from its content): what its "
        "evidence is kept under (`GET /api/events/{event_id}/evidence`)."
    )
    fact: dict[str, Any] = Field(description="The recorded fact in its interchange JSON form.")
    derived: list[dict[str, Any]] = Field(
        default_factory=list,
        description="The derived events (Table 1) the fact produces on the log as it stands.",
    )


class EventPage(BaseModel):
    events: list[LoggedFact]
    next_after: int = Field(
        description="The last position this page looked at: pass as `after` to read on."
    )
    next: str | None = Field(
        default=None,
        description="Opaque cursor of the next page (same filters); null once the page "
        "reached the log's head.",
    )
    head: int


class FactsIngested(BaseModel):
    """What ``POST /api/ingest/facts`` did with a batch (a resent batch appends nothing)."""

    appended: int = Field(description="Facts written to the log now.")
    duplicates: int = Field(description="Facts already in the log (or repeated in the batch).")
    head: int = Field(description="Last position in the event log after the append.")


class CraneLoad(BaseModel):
    """What one crane holds in the live state (``GET /api/ingest/cranes``)."""

    crane: str
    state: Literal["Idle", "Holding", "Error"]
    workpiece: str | None = Field(default=None, description="The workpiece it is coupled to.")
    since: datetime | None = Field(
        default=None, description="When it entered its state; absent: Idle since the start."
    )


class CraneLoads(BaseModel):
    """Every crane's load, for the pipeline's reach-in rule: how an operator's Recover in the
    browser reaches perception."""

    cranes: list[CraneLoad]
    position: int = Field(description="The last log position folded into this state.")


class TelemetryIngested(BaseModel):
    """What ``POST /api/ingest/telemetry`` did with a batch of crane positions."""

    appended: int = Field(description="Positions stored now.")
    duplicates: int = Field(description="Positions already stored for that crane and instant.")


class Problem(BaseModel):
    """An error answer: what went wrong, in words that name the cause."""

    detail: str


class EventIdConflict(BaseModel):
    """409 from ingest: an event id already used by other content; the batch stored nothing."""

    detail: str
    event_id: str = Field(description="The event id that is used by a fact with other content.")


class FloorPlanView(BaseModel):
    width_mm: float
    depth_mm: float
    height_mm: float


class RegionShape(BaseModel):
    name: str
    kind: Literal["yard", "furnace", "forging", "exit"]
    polygon: list[tuple[float, float]] = Field(description="Floor polygon (x, y), mm.")


class CameraView(BaseModel):
    id: str
    role: Literal["longitudinal", "transverse"]
    source: Literal["redacted"] | None = Field(
        description="Whether the camera has a source; its URL is never sent (`redacted`)."
    )
    frame_width_px: int
    frame_height_px: int
    fps: float


class CraneSpec(BaseModel):
    id: str
    name: str
    rail: str


class FurnaceDoorView(BaseModel):
    id: str
    furnace: str
    left: tuple[float, float]
    right: tuple[float, float]
    height_mm: float


class ThresholdsView(BaseModel):
    theta_mm: float
    delta_mm: float


class SiteView(BaseModel):
    """The site's geometry for the floorplan map (``Site.public_view``): camera sources are
    redacted, and calibration matrices are left out (they are the calibration's business)."""

    name: str
    floorplan: FloorPlanView
    regions: list[RegionShape]
    cameras: list[CameraView]
    cranes: list[CraneSpec]
    furnace_doors: list[FurnaceDoorView]
    thresholds: ThresholdsView
    rail_order: dict[str, list[str]] = Field(
        description="Per rail set, its cranes from low x to high x."
    )
    time_zone: str = Field(description="The IANA zone reports cut days and shifts in.")
    shifts: str = Field(description="The shift starts reports cut by default.")
