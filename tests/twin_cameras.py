"""The true cameras the calibration tests measure through: the paper's Fig. 5 layout.

c1 and c2 hang 12 m up at either end of the 67 m yard looking along it; c3 hangs on the y = 0
wall looking across at the furnaces. 640x480, 72 degrees horizontal field of view, no lens
distortion (the site's calibration model has none).
"""

from __future__ import annotations

from sim.camera import PinholeCamera

C1 = PinholeCamera.looking_at(
    "c1", "longitudinal", (500, 11400, 12000), (30000, 11400, 0), horizontal_fov_deg=72
)
C2 = PinholeCamera.looking_at(
    "c2", "longitudinal", (66500, 11400, 12000), (37000, 11400, 0), horizontal_fov_deg=72
)
C3 = PinholeCamera.looking_at(
    "c3", "transverse", (33500, 0, 12000), (33500, 16000, 0), horizontal_fov_deg=72
)
FIG5_CAMERAS = (C1, C2, C3)
