"""Where the twin's true cameras hang: the paper's Fig. 5 layout, and cameras from plain values.

c1 and c2 look along the yard (longitudinal) from high on the two end walls, c3 looks across it
(transverse) from the near long wall, all at 12 m, 640 x 480, 1 FPS (paper 4.1). A scenario's
own camera layout (YAML) is turned into ``CameraPlacement`` values; ``default_cameras`` is the
fallback. Default cameras have no lens distortion (the product's calibration, the paper's
homography, assumes a pinhole); a placement may add one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from sim.camera import PinholeCamera

Distortion = tuple[float, float, float, float, float]


@dataclass(frozen=True)
class CameraPlacement:
    """A camera described the way an installer would: where it is, what it looks at, its lens."""

    camera_id: str
    role: Literal["longitudinal", "transverse"]
    position_mm: tuple[float, float, float]
    target_mm: tuple[float, float, float]
    horizontal_fov_deg: float = 72.0
    width_px: int = 640
    height_px: int = 480
    fps: float = 1.0
    distortion: Distortion = (0.0, 0.0, 0.0, 0.0, 0.0)

    def camera(self) -> PinholeCamera:
        return PinholeCamera.looking_at(
            self.camera_id,
            self.role,
            self.position_mm,
            self.target_mm,
            self.horizontal_fov_deg,
            self.width_px,
            self.height_px,
            self.distortion,
        )


PAPER_LAYOUT: tuple[CameraPlacement, ...] = (
    CameraPlacement("c1", "longitudinal", (500, 11400, 12000), (30000, 11400, 0)),
    CameraPlacement("c2", "longitudinal", (66500, 11400, 12000), (37000, 11400, 0)),
    CameraPlacement("c3", "transverse", (33500, 300, 12000), (33500, 16000, 0)),
)


def default_cameras(placements: tuple[CameraPlacement, ...] = PAPER_LAYOUT) -> list[PinholeCamera]:
    """The paper shop's three true cameras (or those of ``placements``)."""
    return [p.camera() for p in placements]
