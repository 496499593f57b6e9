"""The part of an object a camera actually shows: its visible (modal) box.

``sim.annotate`` boxes a crane by projecting its whole gripper assembly, hidden parts included.
A person labelling video can only draw around what the image shows: where the hoist block is
behind the bridge or an arm behind the workpiece, the projected box reaches over parts no pixel
shows. (Trained and scored on such boxes, the pose model did no better, ``models/pose.md``;
datasets use them only when asked.) ``VisibilityProbe`` renders one object alone
into a scratch depth buffer of the same undistorted canvas the frame was drawn in, keeps the
pixels where that object is the frontmost surface of the frame's own depth buffer, and boxes
them in the true (distorted) image.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sim.annotate import Box
from sim.mesh import Mesh
from sim.raster import Canvas, DistortionMap

SAME_SURFACE = 1e-5
"""Relative inverse-depth slack for "the object itself is frontmost here". Object and frame are
rasterized from the same faces, so at a shown pixel the two values agree to float32 rounding
(about 1e-7); 1e-5 is 0.6 mm at 60 m, far below any real occluder's distance."""


class VisibilityProbe:
    """Visible boxes of single objects in frames drawn through one ``DistortionMap``."""

    def __init__(self, lens: DistortionMap) -> None:
        self.lens = lens
        self._canvas = Canvas(lens.canvas_camera)

    def visible_box(self, mesh: Mesh, frame_inv_depth: NDArray[np.float32]) -> Box | None:
        """(x0, y0, x1, y1) in the true camera's pixels (before vibration and unclipped) around
        the pixels where ``mesh`` is the frontmost surface of ``frame_inv_depth`` (the frame's
        canvas depth, ``mesh`` drawn into it); None where it shows no pixel."""
        canvas = self._canvas
        canvas.inv_depth.fill(0.0)
        if not canvas.draw(mesh, face_haze=False):
            return None
        own = canvas.inv_depth
        shown = (own > 0) & (own >= frame_inv_depth * np.float32(1 - SAME_SURFACE))
        rows = np.flatnonzero(shown.any(axis=1))
        if not len(rows):
            return None
        cols = np.flatnonzero(shown.any(axis=0))
        # integer coordinates are pixel centres: a pixel covers half a pixel either side
        x0, x1 = cols[0] - 0.5, cols[-1] + 0.5
        y0, y1 = rows[0] - 0.5, rows[-1] + 0.5
        xm, ym = (x0 + x1) / 2, (y0 + y1) / 2
        outline = np.array(
            [(x0, y0), (xm, y0), (x1, y0), (x1, ym), (x1, y1), (xm, y1), (x0, y1), (x0, ym)]
        )
        image = self.lens.to_image(outline)
        (u0, v0), (u1, v1) = image.min(axis=0), image.max(axis=0)
        return (float(u0), float(v0), float(u1), float(v1))
