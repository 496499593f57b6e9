"""A z-buffered polygon rasterizer for the twin's cameras, and the lens-distortion remap.

``Canvas`` holds a colour buffer (H, W, 3 BGR uint8) and an inverse-depth buffer (H, W float32,
1 / mm along the optical axis, 0 where nothing was drawn) for an undistorted pinhole view.
``Canvas.draw(mesh)`` culls back faces and faces outside the view, clips faces that cross the
near plane, shades each face (Lambert: a fixed key light plus ambient; emissive faces keep
their colour) with haze by distance, and then, per face, fills its pixels with
``cv2.fillConvexPoly`` and keeps those whose depth wins the per-pixel depth test. The depth is
exact under perspective: for a planar face, 1 / z is affine in the pixel coordinates (u, v), so
each face contributes the plane 1 / z = a u + b v + c. Submission order never matters.

Pixel (u, v) samples the ray through its centre; integer coordinates are pixel centres, as in
``PinholeCamera.project`` and OpenCV.

``DistortionMap`` renders distorted cameras: the scene is drawn into a larger undistorted canvas
and remapped so that every output pixel shows what ``PinholeCamera.project`` puts there.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

from sim.camera import PinholeCamera
from sim.mesh import Colour, Mesh

NEAR_MM = 100.0
KEY_LIGHT = np.array([-0.35, -0.25, 1.0]) / np.linalg.norm([-0.35, -0.25, 1.0])
"""Direction towards the key light (the roof lamps), floorplan frame."""
AMBIENT = 0.42
HAZE: Colour = (52, 55, 58)
HAZE_DISTANCE_MM = 90_000.0
"""Distance over which the hall's dusty air keeps 1/e of a surface's own colour."""
Image = NDArray[np.uint8]
_SHIFT = 4  # fixed-point bits for cv2.fillConvexPoly


def shade(mesh: Mesh, normals: NDArray[np.float64]) -> NDArray[np.float64]:
    """(M, 3) lit colours: Lambert with ``KEY_LIGHT`` and ``AMBIENT``; emissive unchanged."""
    lambert = AMBIENT + (1 - AMBIENT) * np.clip(normals @ KEY_LIGHT, 0.0, 1.0)
    return np.where(mesh.emissive[:, None], mesh.colours, mesh.colours * lambert[:, None])


def haze(colours: NDArray[np.float64], depth_mm: NDArray[np.float64]) -> NDArray[np.float64]:
    keep = np.exp(-np.asarray(depth_mm) / HAZE_DISTANCE_MM)[..., None]
    hazed: NDArray[np.float64] = colours * keep + np.asarray(HAZE) * (1 - keep)
    return hazed


class Canvas:
    """Colour and inverse-depth buffers of an undistorted pinhole camera."""

    def __init__(self, camera: PinholeCamera) -> None:
        if any(camera.distortion):
            raise ValueError("a Canvas renders an undistorted view (see DistortionMap)")
        self.camera = camera
        self.width, self.height = camera.width_px, camera.height_px
        self.colour = np.zeros((self.height, self.width, 3), np.uint8)
        self.inv_depth = np.zeros((self.height, self.width), np.float32)
        self._mask = np.zeros((self.height, self.width), np.uint8)
        self._us = np.arange(self.width, dtype=np.float32)
        self._vs = np.arange(self.height, dtype=np.float32)

    def copy_from(self, other: Canvas) -> None:
        np.copyto(self.colour, other.colour)
        np.copyto(self.inv_depth, other.inv_depth)

    def apply_haze(self) -> None:
        """Haze by each pixel's own depth (for the static layer, drawn without per-face haze)."""
        with np.errstate(divide="ignore"):
            depth = np.where(self.inv_depth > 0, 1.0 / self.inv_depth, np.inf)
        self.colour[:] = np.clip(haze(self.colour.astype(float), depth), 0, 255).astype(np.uint8)

    def draw(self, mesh: Mesh, face_haze: bool = True) -> int:
        """Rasterize ``mesh`` with the depth test; returns the number of faces drawn."""
        if not mesh.face_count:
            return 0
        cam = self.camera
        fx, fy = cam.intrinsics[0, 0], cam.intrinsics[1, 1]
        cx, cy = cam.intrinsics[0, 2], cam.intrinsics[1, 2]
        points = cam.to_camera(mesh.vertices)[mesh.faces]  # (M, K, 3)
        normal = np.cross(points[:, 1] - points[:, 0], points[:, 2] - points[:, 0])
        offset = np.einsum("ij,ij->i", normal, points[:, 0])  # plane: n . X = offset
        size = np.linalg.norm(normal, axis=1) * np.linalg.norm(points[:, 0], axis=1)
        z = points[..., 2]
        keep = (offset < -1e-9 * size) & (z.max(axis=1) > NEAR_MM)  # facing us, not behind
        index = np.flatnonzero(keep)
        if not len(index):
            return 0
        points, normal, offset, z = points[index], normal[index], offset[index], z[index]
        colours = shade(mesh, mesh.normals())[index]
        if face_haze:
            colours = haze(colours, z.mean(axis=1))
        colours_u8 = np.clip(colours, 0, 255).astype(np.uint8)
        a = normal[:, 0] / (fx * offset)
        b = normal[:, 1] / (fy * offset)
        c = (normal[:, 2] - normal[:, 0] * cx / fx - normal[:, 1] * cy / fy) / offset
        crossing = z.min(axis=1) <= NEAR_MM
        with np.errstate(divide="ignore", invalid="ignore"):
            pixels = np.stack([fx * points[..., 0] / z + cx, fy * points[..., 1] / z + cy], axis=-1)
        with np.errstate(invalid="ignore"):
            lo = np.floor(pixels.min(axis=1))
            hi = np.ceil(pixels.max(axis=1)) + 1
        bounds = np.stack(
            [
                np.clip(lo[:, 0], 0, self.width),
                np.clip(lo[:, 1], 0, self.height),
                np.clip(hi[:, 0], 0, self.width),
                np.clip(hi[:, 1], 0, self.height),
            ],
            axis=1,
        )
        on_screen = crossing | ((bounds[:, 2] > bounds[:, 0]) & (bounds[:, 3] > bounds[:, 1]))
        drawn = 0
        for i in np.flatnonzero(on_screen).tolist():
            if crossing[i]:
                clipped = _clip_near(points[i])
                if len(clipped) < 3:
                    continue
                poly = np.stack(
                    [
                        fx * clipped[:, 0] / clipped[:, 2] + cx,
                        fy * clipped[:, 1] / clipped[:, 2] + cy,
                    ],
                    axis=1,
                )
                lo_c, hi_c = np.floor(poly.min(axis=0)), np.ceil(poly.max(axis=0)) + 1
                box = (
                    max(0, int(lo_c[0])),
                    max(0, int(lo_c[1])),
                    min(self.width, int(hi_c[0])),
                    min(self.height, int(hi_c[1])),
                )
                if box[2] <= box[0] or box[3] <= box[1]:
                    continue
            else:
                poly = pixels[i]
                x0, y0, x1, y1 = bounds[i].tolist()
                box = (int(x0), int(y0), int(x1), int(y1))
            self._fill(poly, box, float(a[i]), float(b[i]), float(c[i]), colours_u8[i])
            drawn += 1
        return drawn

    def _fill(
        self,
        poly: NDArray[np.float64],
        box: tuple[int, int, int, int],
        a: float,
        b: float,
        c: float,
        colour: NDArray[np.uint8],
    ) -> None:
        x0, y0, x1, y1 = box
        mask = self._mask[y0:y1, x0:x1]
        mask[:] = 0
        fixed = np.round((poly - (x0, y0)) * (1 << _SHIFT)).astype(np.int32)
        cv2.fillConvexPoly(mask, fixed, 1, cv2.LINE_8, _SHIFT)
        inv = (self._us[x0:x1] * a + c)[None, :] + (self._vs[y0:y1] * b)[:, None]
        target = self.inv_depth[y0:y1, x0:x1]
        win = inv > target
        win &= mask.view(np.bool_)
        np.copyto(target, inv, where=win)
        np.copyto(self.colour[y0:y1, x0:x1], colour, where=win[:, :, None])


def _clip_near(polygon: NDArray[np.float64]) -> NDArray[np.float64]:
    """Sutherland-Hodgman clip of a camera-frame polygon (K, 3) to z >= NEAR_MM."""
    result = []
    count = len(polygon)
    for i in range(count):
        p, q = polygon[i], polygon[(i + 1) % count]
        p_in, q_in = p[2] >= NEAR_MM, q[2] >= NEAR_MM
        if p_in:
            result.append(p)
        if p_in != q_in:
            f = (NEAR_MM - p[2]) / (q[2] - p[2])
            result.append(p + f * (q - p))
    return np.array(result) if result else np.zeros((0, 3))


def _distort(
    x: NDArray[np.float64], y: NDArray[np.float64], d: tuple[float, float, float, float, float]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """OpenCV's radial-tangential model on normalised coordinates (as PinholeCamera.project)."""
    k1, k2, p1, p2, k3 = d
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    return (
        x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
        y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y,
    )


def _undistort(
    xd: NDArray[np.float64], yd: NDArray[np.float64], d: tuple[float, float, float, float, float]
) -> NDArray[np.float64]:
    """(..., 2) undistorted normalised coordinates whose distortion is (xd, yd): Newton's method
    with a numerical Jacobian, checked to 1e-9 (about 1e-6 px)."""
    x, y = xd.copy(), yd.copy()
    step = 1e-7
    for _ in range(30):
        fx, fy = _distort(x, y, d)
        ex, ey = fx - xd, fy - yd
        if max(np.abs(ex).max(), np.abs(ey).max()) < 1e-12:
            break
        ax, ay = _distort(x + step, y, d)
        bx, by = _distort(x, y + step, d)
        j11, j21 = (ax - fx) / step, (ay - fy) / step
        j12, j22 = (bx - fx) / step, (by - fy) / step
        det = j11 * j22 - j12 * j21
        x = x - (j22 * ex - j12 * ey) / det
        y = y - (-j21 * ex + j11 * ey) / det
    fx, fy = _distort(x, y, d)
    if not max(np.abs(fx - xd).max(), np.abs(fy - yd).max()) < 1e-9:
        raise ValueError(f"lens distortion {d} cannot be inverted over the image")
    return np.stack([x, y], axis=-1)


@dataclass(frozen=True)
class DistortionMap:
    """An undistorted canvas camera and the maps that turn its image into the true camera's."""

    camera: PinholeCamera
    canvas_camera: PinholeCamera
    map1: NDArray[np.int16] | None
    map2: NDArray[np.uint16] | None

    @classmethod
    def for_camera(cls, camera: PinholeCamera, margin_px: int = 3) -> DistortionMap:
        if not any(camera.distortion):
            return cls(camera, camera, None, None)
        w, h = camera.width_px, camera.height_px
        k = camera.intrinsics
        us, vs = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
        normalised = _undistort(
            (us - k[0, 2]) / k[0, 0], (vs - k[1, 2]) / k[1, 1], camera.distortion
        )
        u = normalised[..., 0] * k[0, 0] + k[0, 2]
        v = normalised[..., 1] * k[1, 1] + k[1, 2]
        left, top = np.floor(u.min()) - margin_px, np.floor(v.min()) - margin_px
        width = int(np.ceil(u.max()) - left) + margin_px + 1
        height = int(np.ceil(v.max()) - top) + margin_px + 1
        canvas_k = k.copy()
        canvas_k[0, 2] -= left
        canvas_k[1, 2] -= top
        canvas_camera = PinholeCamera(
            camera.camera_id,
            camera.role,
            width,
            height,
            canvas_k,
            camera.rotation,
            camera.translation,
        )
        map1, map2 = cv2.convertMaps(
            (u - left).astype(np.float32), (v - top).astype(np.float32), cv2.CV_16SC2
        )
        return cls(camera, canvas_camera, map1, map2)

    def to_image(self, canvas_px: NDArray[np.float64]) -> NDArray[np.float64]:
        """(N, 2) canvas pixels to the (N, 2) true-camera pixels that show them."""
        canvas_px = np.asarray(canvas_px, dtype=float)
        if self.map1 is None:
            return canvas_px.copy()
        k = self.canvas_camera.intrinsics
        # a point on each pixel's ray, in the camera frame, then back to the floorplan
        rays = np.stack(
            [
                (canvas_px[:, 0] - k[0, 2]) / k[0, 0],
                (canvas_px[:, 1] - k[1, 2]) / k[1, 1],
                np.ones(len(canvas_px)),
            ],
            axis=1,
        )
        cam = self.camera
        points = (rays * 1000.0 - cam.translation) @ cam.rotation
        pixels, _ = cam.project(points)
        return pixels

    def apply(self, image: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """The canvas image as the true (distorted) camera sees it."""
        if self.map1 is None or self.map2 is None:
            return image
        return cast(Image, cv2.remap(image, self.map1, self.map2, cv2.INTER_LINEAR))
