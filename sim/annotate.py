"""Per camera and frame, the 2-D ground truth a pose model should output (paper 4.2.1, Fig. 6).

Two classes, as the paper's pose estimator:

- ``crane``: the box is the projected bounding box of the gripper assembly (hoist block, shaft,
  tong hinge, both arms and their jaw plates: ``sim.scene.gripper_assembly``), the part of the
  crane that hangs below the bridge and that the keypoints belong to; bridge, trolley and ropes
  are left out because they span the whole image and say nothing about the grasp. Keypoints:
  gripper centre (the tong hinge), left arm tip, right arm tip (left towards smaller y).
  A rendered frame also gives each crane its visible box (``visible_box``, ``sim.visibility``):
  around the pixels that show the assembly, as a person labelling the image would draw it.
  Datasets and the box AP use the projected box unless asked for the visible one
  (``Annotation.labelled_box``; ``--boxes visible``): trained and scored on visible boxes, the
  pose model did no better (``models/pose.md``).
- ``door``: the box is the projected door opening (between the site's left and right edge,
  floor to ``height_mm``). Keypoints: the opening's bottom corners, left edge and right edge,
  which are the site's ``furnace_doors`` floor points, so a homography maps them straight back.

Pixels come from the true camera (``PinholeCamera.project``, lens distortion included) plus the
frame's vibration offset. Boxes are clipped to the frame; an object with no part in the frame
gets no annotation. Keypoint visibility follows COCO / Ultralytics: 0 outside the frame (or
behind the camera), 1 in the frame but hidden behind other geometry, 2 visible. Hidden means
the rendered depth buffer has a surface more than ``OCCLUSION_TOLERANCE_MM`` in front of the
keypoint at every pixel of its 3 x 3 neighbourhood (so a one-pixel rope or an edge does not hide
it, and the keypoint's own part, within the tolerance, never does).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from backend.domain.site import Site
from backend.domain.timestamps import format_time
from sim.camera import PinholeCamera
from sim.mesh import Mesh
from sim.scene import gripper_assembly
from sim.state import ShopSnapshot

Box = tuple[float, float, float, float]
BoxKind = Literal["projected", "visible"]
"""Which box labels a crane: the projection of the whole assembly, or the part the image shows."""

OCCLUSION_TOLERANCE_MM = 300.0
CRANE_KEYPOINTS = ("gripper_centre", "left_arm_tip", "right_arm_tip")
DOOR_KEYPOINTS = ("left_edge", "right_edge")


def occluded(visibilities: Iterable[int]) -> bool:
    """True when some keypoints are in the frame and all of those are hidden (v = 1): the box
    is in the frame but the camera sees nothing of the object (a crane's tongs behind the other
    crane's bridge). Such objects are not labelled for training nor scored: an annotator would
    not mark what no one can see, and a model taught to would learn to guess."""
    in_frame = [v for v in visibilities if v > 0]
    return bool(in_frame) and all(v == 1 for v in in_frame)


def clipped_box(
    box_px: tuple[float, float, float, float], width_px: float, height_px: float
) -> tuple[float, float, float, float] | None:
    """(x0, y0, x1, y1) clipped to a width x height frame; None if nothing of it is left."""
    x0, y0, x1, y1 = box_px
    x0, x1 = min(max(x0, 0.0), width_px), min(max(x1, 0.0), width_px)
    y0, y1 = min(max(y0, 0.0), height_px), min(max(y1, 0.0), height_px)
    if x1 - x0 <= 0 or y1 - y0 <= 0:
        return None
    return (x0, y0, x1, y1)


@dataclass(frozen=True)
class Keypoint:
    name: str
    x_px: float
    y_px: float
    visibility: Literal[0, 1, 2]


@dataclass(frozen=True)
class Annotation:
    kind: Literal["crane", "door"]
    object_id: str
    box_px: tuple[float, float, float, float]
    """(x0, y0, x1, y1), clipped to the frame."""
    keypoints: tuple[Keypoint, ...]
    visible_box_px: tuple[float, float, float, float] | None = None
    """(x0, y0, x1, y1) around the pixels that show the object (``sim.visibility``), clipped to
    the frame and to ``box_px``; None where the render did not measure it (doors, files written
    before it) or where nothing of the object shows."""
    nothing_shown: bool = False
    """The render measured the object and no pixel of the frame shows it (written
    ``"visible_box": null``)."""

    def labelled_box(self, boxes: BoxKind = "projected") -> Box | None:
        """The box a dataset labels the object with: ``box_px``, or with ``"visible"`` the part
        the image shows (``box_px`` where the render did not measure it, None where nothing of
        the object shows)."""
        if boxes == "projected" or (self.visible_box_px is None and not self.nothing_shown):
            return self.box_px
        return self.visible_box_px

    @property
    def occluded(self) -> bool:
        """Hidden from this camera: every keypoint in the frame is behind other geometry."""
        return occluded(k.visibility for k in self.keypoints)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Annotation:
        keypoints = tuple(
            Keypoint(str(name), float(x), float(y), int(v))  # type: ignore[arg-type]
            for name, x, y, v in data["keypoints"]
        )
        x0, y0, x1, y1 = (float(v) for v in data["box"])
        visible = None
        if data.get("visible_box") is not None:
            v0, w0, v1, w1 = (float(v) for v in data["visible_box"])
            visible = (v0, w0, v1, w1)
        nothing_shown = "visible_box" in data and data["visible_box"] is None
        box = (x0, y0, x1, y1)
        return cls(data["class"], str(data["id"]), box, keypoints, visible, nothing_shown)

    def to_json(self) -> dict[str, Any]:
        record: dict[str, Any] = {
            "class": self.kind,
            "id": self.object_id,
            "box": [round(v, 2) for v in self.box_px],
            "keypoints": [
                [k.name, round(k.x_px, 2), round(k.y_px, 2), k.visibility] for k in self.keypoints
            ],
        }
        if self.visible_box_px is not None:
            record["visible_box"] = [round(v, 2) for v in self.visible_box_px]
        elif self.nothing_shown:
            record["visible_box"] = None
        return record


def frame_record(
    index: int,
    time: datetime,
    status: str,
    offset_px: tuple[float, float],
    annotations: Sequence[Annotation],
) -> dict[str, Any]:
    """One line of a camera's annotation file (JSONL): what frame ``index`` shows."""
    return {
        "frame": index,
        "time": format_time(time),
        "status": status,
        "offset_px": [round(offset_px[0], 4), round(offset_px[1], 4)],
        "annotations": [a.to_json() for a in annotations],
    }


@dataclass(frozen=True)
class DepthView:
    """The rendered depth of one frame, in its undistorted canvas camera."""

    camera: PinholeCamera
    inv_depth: NDArray[np.float32]
    """(H, W) 1 / depth in mm along the optical axis; 0 where nothing was drawn."""

    def occluded(
        self, points_mm: NDArray[np.float64], tolerance_mm: float = OCCLUSION_TOLERANCE_MM
    ) -> NDArray[np.bool_]:
        """(N,) whether something lies in front of each point at all of its 3 x 3 pixels."""
        pixels, depth = self.camera.project(points_mm)
        h, w = self.inv_depth.shape
        with np.errstate(invalid="ignore"):
            col = np.rint(pixels[:, 0])
            row = np.rint(pixels[:, 1])
            valid = (depth > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
        farthest = np.full(len(points_mm), np.inf, dtype=np.float64)
        if valid.any():
            c, r = col[valid].astype(int), row[valid].astype(int)
            patch = np.full((len(c), 9), np.inf)
            for k, (dr, dc) in enumerate((a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)):
                rr, cc = r + dr, c + dc
                ok = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
                patch[ok, k] = self.inv_depth[rr[ok], cc[ok]]
            farthest[valid] = patch.min(axis=1)  # smallest 1/z: the deepest surface nearby
        limit = 1.0 / np.maximum(depth - tolerance_mm, 1e-6)
        hidden: NDArray[np.bool_] = valid & (farthest > limit)
        return hidden


@dataclass(frozen=True)
class Target:
    """One object to annotate, in 3-D: the points whose projection bounds its box, and its
    keypoints (``sim.annotate`` module docstring)."""

    kind: Literal["crane", "door"]
    object_id: str
    outline_mm: NDArray[np.float64]
    keypoints_mm: NDArray[np.float64]
    names: tuple[str, ...]
    mesh: Mesh | None = None
    """The object's own geometry, for its visible box (``sim.visibility``); None for doors."""


def targets(site: Site, snapshot: ShopSnapshot) -> list[Target]:
    """The cranes and furnace doors of ``snapshot`` (the same for every camera)."""
    found = []
    for crane in snapshot.cranes:
        left, right = crane.arm_tips
        keypoints = np.array([crane.gripper_centre, left, right])
        assembly = gripper_assembly(crane)
        found.append(
            Target("crane", crane.crane_id, assembly.vertices, keypoints, CRANE_KEYPOINTS, assembly)
        )
    for door in site.furnace_doors:
        (lx, ly), (rx, ry) = door.left, door.right
        outline = np.array(
            [(lx, ly, 0.0), (rx, ry, 0.0), (lx, ly, door.height_mm), (rx, ry, door.height_mm)]
        )
        keypoints = np.array([(lx, ly, 0.0), (rx, ry, 0.0)])
        found.append(Target("door", door.id, outline, keypoints, DOOR_KEYPOINTS))
    return found


def annotate(
    site: Site,
    snapshot: ShopSnapshot,
    camera: PinholeCamera,
    depth: DepthView | None,
    offset_px: tuple[float, float] = (0.0, 0.0),
) -> list[Annotation]:
    """The cranes and doors of ``snapshot`` as ``camera`` shows them (see module docstring)."""
    return annotate_targets(targets(site, snapshot), camera, depth, offset_px)


def annotate_targets(
    found: list[Target],
    camera: PinholeCamera,
    depth: DepthView | None,
    offset_px: tuple[float, float] = (0.0, 0.0),
    visible: Mapping[str, Box | None] | None = None,
) -> list[Annotation]:
    """``targets`` as ``camera`` shows them, shifted by the frame's vibration ``offset_px``.

    ``visible`` holds, by object id, the box around the pixels that show an object (true-camera
    pixels before the vibration; ``sim.visibility``), None for one no pixel shows. An object it
    names gets that box, or is marked ``nothing_shown`` where nothing of it shows in the frame.
    """
    if not found:
        return []
    outlines = [t.outline_mm for t in found]
    keypoints = [t.keypoints_mm for t in found]
    points = np.vstack(outlines + keypoints)
    pixels, z = camera.project(points)
    pixels += np.asarray(offset_px, dtype=float)
    all_keypoints = np.vstack(keypoints)
    hidden_all = (
        depth.occluded(all_keypoints) if depth is not None else np.zeros(len(all_keypoints), bool)
    )
    inside_all = camera.in_frame(pixels) & (z > 0)
    w, h = camera.width_px, camera.height_px
    annotations = []
    o_start = 0
    k_start = sum(len(o) for o in outlines)
    k_local = 0
    for target in found:
        o_end = o_start + len(target.outline_mm)
        corners = pixels[o_start:o_end][z[o_start:o_end] > 0]
        o_start = o_end
        count = len(target.keypoints_mm)
        kp = pixels[k_start : k_start + count]
        inside = inside_all[k_start : k_start + count]
        hidden = hidden_all[k_local : k_local + count]
        k_start += count
        k_local += count
        if not len(corners):
            continue
        x0, y0 = np.clip(corners.min(axis=0), 0, [w, h])
        x1, y1 = np.clip(corners.max(axis=0), 0, [w, h])
        if x1 - x0 < 1 or y1 - y0 < 1:
            continue
        marks = []
        for name, (u, v), seen, behind in zip(target.names, kp, inside, hidden, strict=True):
            visibility: Literal[0, 1, 2] = 0 if not seen else (1 if behind else 2)
            u_px = float(u) if math.isfinite(u) else 0.0
            v_px = float(v) if math.isfinite(v) else 0.0
            marks.append(Keypoint(name, u_px, v_px, visibility))
        box = (float(x0), float(y0), float(x1), float(y1))
        shown = None
        measured = visible.get(target.object_id) if visible is not None else None
        if measured is not None:
            dx, dy = offset_px
            # within the projected box: the fill's pixel rounding may reach a pixel beyond it
            shown = clipped_box(
                (
                    max(measured[0] + dx, x0),
                    max(measured[1] + dy, y0),
                    min(measured[2] + dx, x1),
                    min(measured[3] + dy, y1),
                ),
                w,
                h,
            )
        nothing_shown = visible is not None and target.object_id in visible and shown is None
        annotations.append(
            Annotation(target.kind, target.object_id, box, tuple(marks), shown, nothing_shown)
        )
    return annotations
