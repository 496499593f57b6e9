"""The twin's cameras at work: a ShopSnapshot in, one realistic frame per camera out.

``Renderer(site, cameras, realism, seed)`` draws the static shop (``sim.scene.static_scene``
plus, per camera, the hanging chains of ``Realism.occlusion``) once per camera into a cached
colour + depth canvas, with haze by per-pixel depth. Door panels are drawn over a copy of it
whenever a door's opening changes (cached by the doors' open fractions). Per frame only the
cranes and workpieces (a few hundred faces) are rasterized over that cache with the depth test
(``sim.raster``); the canvas is remapped through the lens distortion, then ``sim.effects``
applies the realism, and ``sim.annotate`` writes the 2-D ground truth, shifted with the
frame's vibration, each crane's visible box measured by ``sim.visibility``.

``Frame.status`` is ``ok``, ``dropped`` (a black frame: the camera sent nothing; the video keeps
its constant frame rate so frame index and time stay tied, and the timestamps file says which
frames were lost) or ``frozen`` (the last good frame and its annotations repeated). A freeze
with no earlier frame renders normally and counts as ``ok``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime

import numpy as np
from numpy.typing import NDArray

from backend.domain.site import Site
from sim.annotate import Annotation, DepthView, Target, annotate_targets, targets
from sim.camera import PinholeCamera
from sim.effects import CameraEffects, FrameStatus, Realism, Vec3, frame_rng
from sim.mesh import Mesh, box, concat
from sim.raster import Canvas, DistortionMap
from sim.scene import door_meshes, dynamic_scene, static_scene
from sim.state import ShopSnapshot
from sim.visibility import VisibilityProbe

CHAIN: Vec3 = (30.0, 32.0, 34.0)
OCCLUDER: Vec3 = (58.0, 60.0, 64.0)


@dataclass(frozen=True)
class Frame:
    camera_id: str
    time: datetime
    status: FrameStatus
    image: NDArray[np.uint8]
    """(H, W, 3) BGR, as the camera sends it."""
    offset_px: tuple[float, float]
    """The vibration shift (dx, dy) applied to this image (and to its annotations)."""
    annotations: tuple[Annotation, ...]
    depth: DepthView | None
    """The rendered depth (None when the frame was not rendered: dropped or frozen)."""


class Renderer:
    """Renders snapshots through every camera; realism may be one for all or one per camera."""

    def __init__(
        self,
        site: Site,
        cameras: Sequence[PinholeCamera],
        realism: Realism | Mapping[str, Realism] | None = None,
        seed: int = 0,
        start: datetime | None = None,
    ) -> None:
        self.site = site
        self.seed = seed
        self.start = start
        static = static_scene(site)
        self.views = []
        for index, camera in enumerate(cameras):
            if isinstance(realism, Mapping):
                camera_realism = realism.get(camera.camera_id, Realism())
            else:
                camera_realism = realism if realism is not None else Realism()
            self.views.append(CameraView(site, camera, index, camera_realism, seed, static))

    def render(self, snapshot: ShopSnapshot) -> dict[str, Frame]:
        """One frame per camera, keyed by camera id."""
        if self.start is None:
            self.start = snapshot.time
        elapsed = (snapshot.time - self.start).total_seconds()
        dynamic = dynamic_scene(self.site, snapshot)
        found = targets(self.site, snapshot)
        return {v.camera.camera_id: v.frame(snapshot, dynamic, found, elapsed) for v in self.views}


class CameraView:
    """One camera's caches (static canvas, door layer, distortion maps, effects) and state."""

    def __init__(
        self,
        site: Site,
        camera: PinholeCamera,
        index: int,
        realism: Realism,
        seed: int,
        static: Mesh,
    ) -> None:
        self.site, self.camera, self.index = site, camera, index
        self.realism, self.seed = realism, seed
        self.lens = DistortionMap.for_camera(camera)
        canvas_camera = self.lens.canvas_camera
        self._static = Canvas(canvas_camera)
        rng = np.random.default_rng([seed, index, 2**33])
        chains = hanging_chains(site, camera, realism.occlusion, rng)
        self._static.draw(concat([static, chains, occluder_boxes(realism.occluders)]), False)
        self._static.apply_haze()
        self._doors = Canvas(canvas_camera)
        self._doors_key: tuple[float, ...] | None = None
        self._work = Canvas(canvas_camera)
        self._probe = VisibilityProbe(self.lens)
        self.effects = CameraEffects(
            realism, camera.width_px, camera.height_px, seed, index, _hot_spots(site, camera)
        )
        self._last: Frame | None = None

    def draw(
        self, snapshot: ShopSnapshot, dynamic: Mesh | None = None
    ) -> tuple[NDArray[np.uint8], DepthView]:
        """The clean image (lens distortion applied, no effects) and its depth."""
        key = tuple(round(d.open_fraction, 3) for d in snapshot.doors)
        if key != self._doors_key:
            self._doors.copy_from(self._static)
            self._doors.draw(door_meshes(self.site, snapshot.doors))
            self._doors_key = key
        self._work.copy_from(self._doors)
        self._work.draw(dynamic if dynamic is not None else dynamic_scene(self.site, snapshot))
        image = self.lens.apply(self._work.colour)
        depth = DepthView(self.lens.canvas_camera, self._work.inv_depth.copy())
        return (image.copy() if image is self._work.colour else image), depth

    def frame(
        self, snapshot: ShopSnapshot, dynamic: Mesh, found: list[Target], elapsed_s: float
    ) -> Frame:
        status = self.realism.status(elapsed_s)
        cam = self.camera
        if status == "dropped":
            black = np.zeros((cam.height_px, cam.width_px, 3), np.uint8)
            return Frame(cam.camera_id, snapshot.time, "dropped", black, (0.0, 0.0), (), None)
        if status == "frozen" and self._last is not None:
            last = self._last
            return Frame(
                cam.camera_id,
                snapshot.time,
                "frozen",
                last.image,
                last.offset_px,
                last.annotations,
                None,
            )
        clean, depth = self.draw(snapshot, dynamic)
        rng = frame_rng(self.seed, self.index, elapsed_s)
        offset = self.effects.vibration(rng)
        image = self.effects.apply(clean, elapsed_s, rng, offset)
        visible = {
            t.object_id: self._probe.visible_box(t.mesh, self._work.inv_depth)
            for t in found
            if t.mesh is not None
        }
        annotations = tuple(annotate_targets(found, cam, depth, offset, visible))
        frame = Frame(cam.camera_id, snapshot.time, "ok", image, offset, annotations, depth)
        self._last = frame
        return frame


def hanging_chains(
    site: Site, camera: PinholeCamera, occlusion: float, rng: np.random.Generator
) -> Mesh:
    """Chains hanging from brackets 2-5 m in front of the lens: partial occlusion as geometry."""
    count = round(float(np.clip(occlusion, 0.0, 1.0)) * 4)
    centre = camera.centre_mm
    forward = camera.rotation[2].copy()
    forward[2] = 0.0
    forward /= np.linalg.norm(forward) or 1.0
    right = np.array([forward[1], -forward[0], 0.0])
    half_fov = np.arctan(camera.width_px / 2 / camera.intrinsics[0, 0])
    parts = []
    for _ in range(count):
        distance = rng.uniform(2000, 5000)
        lateral = distance * np.tan(rng.uniform(-0.7, 0.7) * half_fov)
        x, y, _ = centre + forward * distance + right * lateral
        top = min(centre[2] + 1500, site.floorplan.height_mm)
        bottom = centre[2] - rng.uniform(1200, 3500)
        parts.append(box((x - 35, y - 35, bottom), (x + 35, y + 35, top), CHAIN))
        parts.append(box((x - 120, y - 60, bottom - 250), (x + 120, y + 60, bottom), CHAIN))
    return concat(parts)


def occluder_boxes(boxes: Sequence[tuple[Vec3, Vec3]]) -> Mesh:
    """A scenario's static occluders (a column, a hanging ladle) as grey boxes."""
    return concat([box(lo, hi, OCCLUDER) for lo, hi in boxes])


def _hot_spots(site: Site, camera: PinholeCamera) -> list[tuple[float, float]]:
    """Image positions of the furnace doors and the press, where smoke and steam are densest."""
    points = [
        ((d.left[0] + d.right[0]) / 2, (d.left[1] + d.right[1]) / 2, d.height_mm / 2)
        for d in site.furnace_doors
    ]
    for region in site.regions:
        if region.kind == "forging":
            xs, ys = zip(*region.polygon, strict=True)
            points.append(((min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2, 3000.0))
    if not points:
        return []
    pixels, depth = camera.project(np.array(points))
    return [(float(u), float(v)) for (u, v), z in zip(pixels, depth, strict=True) if z > 0]
