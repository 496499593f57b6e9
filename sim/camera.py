"""The twin's true cameras: pinhole models with pose and optional radial-tangential distortion.

These matrices are the twin's secret: they render the video and project the ground truth, and
go into ``truth/`` only. The product sees a camera solely through the calibration that
``forgetrace calibrate`` estimates from measured points (DESIGN.md, "The digital twin").
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class PinholeCamera:
    camera_id: str
    role: Literal["longitudinal", "transverse"]
    width_px: int
    height_px: int
    intrinsics: Array
    """K, 3x3."""
    rotation: Array
    """R, 3x3: floorplan frame to camera frame (x right, y down, z forward)."""
    translation: Array
    """t, (3,): camera frame = R @ world + t."""
    distortion: tuple[float, float, float, float, float] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))
    """OpenCV order (k1, k2, p1, p2, k3)."""

    @classmethod
    def looking_at(
        cls,
        camera_id: str,
        role: Literal["longitudinal", "transverse"],
        position_mm: tuple[float, float, float],
        target_mm: tuple[float, float, float],
        horizontal_fov_deg: float,
        width_px: int = 640,
        height_px: int = 480,
        distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0),
    ) -> PinholeCamera:
        """A camera at ``position_mm`` aimed at ``target_mm``, image rows parallel to the floor."""
        centre = np.asarray(position_mm, dtype=float)
        forward = np.asarray(target_mm, dtype=float) - centre
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, [0.0, 0.0, 1.0])
        if np.linalg.norm(right) < 1e-9:
            raise ValueError(f"camera {camera_id} looks straight down: no 'right' direction")
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        rotation = np.stack([right, down, forward])
        focal = (width_px / 2) / np.tan(np.radians(horizontal_fov_deg) / 2)
        intrinsics = np.array(
            [[focal, 0.0, width_px / 2], [0.0, focal, height_px / 2], [0.0, 0.0, 1.0]]
        )
        return cls(
            camera_id,
            role,
            width_px,
            height_px,
            intrinsics,
            rotation,
            -rotation @ centre,
            distortion,
        )

    @property
    def centre_mm(self) -> Array:
        """The optical centre in the floorplan frame."""
        return -self.rotation.T @ self.translation

    @property
    def projection_matrix(self) -> Array:
        """P = K [R | t], 3x4 (ignores distortion)."""
        matrix: Array = self.intrinsics @ np.hstack([self.rotation, self.translation[:, None]])
        return matrix

    def to_camera(self, points_mm: Array) -> Array:
        """(N, 3) floorplan points to (N, 3) camera-frame points."""
        points: Array = np.asarray(points_mm, dtype=float) @ self.rotation.T + self.translation
        return points

    def project(self, points_mm: Array) -> tuple[Array, Array]:
        """(N, 3) floorplan points to ((N, 2) pixels, (N,) depth in mm along the optical axis).

        Points behind the camera get NaN pixels and their (non-positive) depth.
        """
        cam = self.to_camera(points_mm)
        depth = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = cam[:, 0] / depth
            yn = cam[:, 1] / depth
        k1, k2, p1, p2, k3 = self.distortion
        r2 = xn * xn + yn * yn
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        xd = xn * radial + 2 * p1 * xn * yn + p2 * (r2 + 2 * xn * xn)
        yd = yn * radial + p1 * (r2 + 2 * yn * yn) + 2 * p2 * xn * yn
        fx, fy = self.intrinsics[0, 0], self.intrinsics[1, 1]
        cx, cy = self.intrinsics[0, 2], self.intrinsics[1, 2]
        pixels = np.stack([fx * xd + cx, fy * yd + cy], axis=1)
        pixels[depth <= 0] = np.nan
        return pixels, depth

    def in_frame(self, pixels: Array) -> NDArray[np.bool_]:
        """Which pixels fall inside the image."""
        u, v = pixels[:, 0], pixels[:, 1]
        with np.errstate(invalid="ignore"):
            return (u >= 0) & (u < self.width_px) & (v >= 0) & (v < self.height_px)
