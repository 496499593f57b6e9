"""What the twin's shop looks like at one instant: the hand-off between operations and rendering.

``sim.operations`` produces one ``ShopSnapshot`` per time step; ``sim.render`` draws it through
each camera and ``sim.truth`` writes what it shows. Everything is in the floorplan frame of the
site (origin at a yard corner, x along the long axis, z up), millimetres, degrees Celsius.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Literal

TONG_LENGTH_MM = 1800.0
"""From the hinge (the gripper centre keypoint) down to the arm tips."""


@dataclass(frozen=True, slots=True)
class CraneSnapshot:
    """An overhead crane: bridge along x, trolley along y, hoist in z, tongs that open and close."""

    crane_id: str
    bridge_x_mm: float
    trolley_y_mm: float
    tip_z_mm: float
    """Height of the tong arm tips above the floor (the hoist's position)."""
    tong_opening_mm: float
    """Distance between the two arm tips (they open along y, across the bridge)."""
    holding: str | None = None
    """The workpiece gripped between the arms, if any."""

    @property
    def representative_point(self) -> tuple[float, float, float]:
        """The paper's choice: the midpoint of the arm tips."""
        return (self.bridge_x_mm, self.trolley_y_mm, self.tip_z_mm)

    @property
    def gripper_centre(self) -> tuple[float, float, float]:
        return (self.bridge_x_mm, self.trolley_y_mm, self.tip_z_mm + TONG_LENGTH_MM)

    @property
    def arm_tips(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(left, right) arm tips; left is towards smaller y."""
        half = self.tong_opening_mm / 2
        x, y, z = self.representative_point
        return ((x, y - half, z), (x, y + half, z))


@dataclass(frozen=True, slots=True)
class WorkpieceSnapshot:
    """A forging workpiece: a cylinder lying along ``yaw_deg`` (0 = along x)."""

    workpiece_id: str
    x_mm: float
    y_mm: float
    z_mm: float
    """Height of the cylinder's lowest point (0 when it lies on the floor)."""
    length_mm: float
    diameter_mm: float
    yaw_deg: float
    temperature_c: float
    """Surface temperature: above about 550 C steel glows visibly."""
    where: Literal["placed", "carried"]


@dataclass(frozen=True, slots=True)
class DoorSnapshot:
    door_id: str
    open_fraction: float
    """0 closed, 1 fully open (the door slides up)."""


@dataclass(frozen=True, slots=True)
class ShopSnapshot:
    time: datetime
    cranes: tuple[CraneSnapshot, ...]
    workpieces: tuple[WorkpieceSnapshot, ...]
    """Only workpieces inside the shop: registered and not yet dispatched."""
    doors: tuple[DoorSnapshot, ...]
