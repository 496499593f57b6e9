"""Response models of the analytics routes (``backend.api.analytics``): the OpenAPI schema says
what a residence, a transit and a crane's utilization hold, and in which unit."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

from backend.domain.timestamps import UtcTime


class RegionView(BaseModel):
    name: str
    kind: str


class ResidenceView(BaseModel):
    workpiece: str
    region: str | None = Field(description="The site's region at the place it rested, if any.")
    region_kind: str | None
    x: float = Field(description="Where it rested, mm.")
    y: float
    start: UtcTime
    end: UtcTime | None = Field(description="None: still resting at `until`.")
    resting: bool = Field(description="Still resting at `until` (an open interval).")
    duration_s: float = Field(description="Start to end (to `until` while resting), seconds.")
    in_range_s: float = Field(description="The part inside [since, until], seconds.")
    ended_by: str | None = Field(description="Grasp, RecoverHolding or Outgoing.")


class TransitView(BaseModel):
    workpiece: str
    crane: str | None = Field(description="The crane that carried it.")
    from_region: str | None
    to_region: str | None = Field(description="None: still carried, or carried out of the shop.")
    start: UtcTime
    end: UtcTime | None
    carried: bool = Field(description="Still carried at `until`.")
    duration_s: float


class Residences(BaseModel):
    """The Gantt of workpiece residence (the paper's Fig. 12) over [since, until]."""

    site: str
    since: UtcTime
    until: UtcTime
    regions: list[RegionView] = Field(description="The site's regions, in site order.")
    workpieces: list[str] = Field(description="Gantt rows: by their first residence's start.")
    residences: list[ResidenceView]
    transits: list[TransitView]


class CraneUsage(BaseModel):
    crane: str
    name: str
    operations: int = Field(description="Handling operations: Grasp + Release events.")
    grasps: int
    releases: int
    recoveries: int = Field(description="RecoverIdle + RecoverHolding, counted apart.")
    fails: int
    holding_s: float = Field(description="In Holding, seconds.")
    moving_empty_s: float = Field(description="Idle but travelling (telemetry), seconds.")
    busy_s: float = Field(description="holding_s + moving_empty_s.")
    idle_s: float = Field(description="Idle and standing, seconds.")
    error_s: float = Field(description="In Error, seconds.")
    utilization: float = Field(description="busy_s over the period's length (0 to 1).")
    telemetry_samples: int = Field(description="Positions the movement was measured from.")


class PeriodUsage(BaseModel):
    label: str
    kind: Literal["shift", "day", "range"]
    shift: str | None
    start: UtcTime
    end: UtcTime
    length_s: float
    cranes: list[CraneUsage]


class ShiftView(BaseModel):
    name: str
    start: str = Field(description="Local wall-clock start, HH:MM.")


class Utilization(BaseModel):
    """Crane utilization per period; the quantities are defined in backend.domain.analytics."""

    site: str
    since: UtcTime
    until: UtcTime
    by: Literal["shift", "day", "range"]
    tz: str = Field(description="The IANA time zone days and shifts are cut in.")
    shifts: list[ShiftView] | None
    moving_mm_s: float = Field(description="Speed above which an idle crane counts as moving.")
    max_gap_s: float = Field(description="Telemetry gaps longer than this count as standing.")
    totals: list[CraneUsage] = Field(description="Each crane over the whole [since, until].")
    periods: list[PeriodUsage]
