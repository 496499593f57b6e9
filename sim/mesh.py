"""Polygon meshes for the twin's renderer: boxes, beams and prisms with a colour per face.

A ``Mesh`` holds vertices (N, 3) in the floorplan frame (mm) and faces (M, K) of vertex indices:
each face is a planar convex polygon wound counter-clockwise seen from outside (so the outward
normal is (v1 - v0) x (v2 - v0)), padded to K by repeating its last vertex; a triangle is the
K = 3 case. Quads and octagons are kept whole rather than split into triangles because the
rasterizer's cost is per polygon. Each face has a base colour (BGR, 0..255) and an emissive flag:
emissive faces (hot steel, the glow inside a furnace, lamps) keep their colour under any light.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Vec3 = tuple[float, float, float]
Colour = tuple[float, float, float]
"""BGR, 0..255 (OpenCV's channel order)."""

# Corners of the unit cube by (sx, sy, sz) bits, and its faces counter-clockwise from outside.
_CUBE_SIGNS = np.array(
    [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float
)
_CUBE_FACES = np.array(
    [
        [0, 1, 3, 2],  # -x
        [4, 6, 7, 5],  # +x
        [0, 4, 5, 1],  # -y
        [2, 3, 7, 6],  # +y
        [0, 2, 6, 4],  # -z
        [1, 5, 7, 3],  # +z
    ]
)


@dataclass(frozen=True)
class Mesh:
    vertices: NDArray[np.float64]
    """(N, 3) floorplan coordinates, mm."""
    faces: NDArray[np.int64]
    """(M, K) vertex indices of planar convex polygons, padded with their last vertex."""
    colours: NDArray[np.float64]
    """(M, 3) base colour per face, BGR 0..255."""
    emissive: NDArray[np.bool_]
    """(M,) faces that emit light and ignore shading."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "vertices", np.asarray(self.vertices, dtype=np.float64))
        object.__setattr__(self, "faces", np.asarray(self.faces, dtype=np.int64))
        object.__setattr__(self, "colours", np.asarray(self.colours, dtype=np.float64))
        object.__setattr__(self, "emissive", np.asarray(self.emissive, dtype=np.bool_))
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise ValueError(f"vertices must be (N, 3), got {self.vertices.shape}")
        if self.faces.ndim != 2 or (self.faces.size and self.faces.shape[1] < 3):
            raise ValueError(f"faces must be (M, K>=3), got {self.faces.shape}")
        count = len(self.faces)
        if self.colours.shape != (count, 3) or self.emissive.shape != (count,):
            raise ValueError("colours must be (M, 3) and emissive (M,) for M faces")

    @classmethod
    def empty(cls) -> Mesh:
        return cls(
            np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), np.zeros((0, 3)), np.zeros(0, bool)
        )

    @property
    def face_count(self) -> int:
        return len(self.faces)

    def normals(self) -> NDArray[np.float64]:
        """(M, 3) unit outward normals."""
        v = self.vertices[self.faces[:, :3]]
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        length = np.linalg.norm(n, axis=1, keepdims=True)
        unit: NDArray[np.float64] = np.divide(n, length, out=np.zeros_like(n), where=length > 0)
        return unit


def concat(meshes: Sequence[Mesh]) -> Mesh:
    """One mesh holding all faces of ``meshes`` (faces padded to the widest polygon)."""
    meshes = [m for m in meshes if m.face_count]
    if not meshes:
        return Mesh.empty()
    width = max(m.faces.shape[1] for m in meshes)
    faces, offset = [], 0
    for m in meshes:
        f = m.faces + offset
        if f.shape[1] < width:
            f = np.hstack([f, np.repeat(f[:, -1:], width - f.shape[1], axis=1)])
        faces.append(f)
        offset += len(m.vertices)
    return Mesh(
        np.vstack([m.vertices for m in meshes]),
        np.vstack(faces),
        np.vstack([m.colours for m in meshes]),
        np.concatenate([m.emissive for m in meshes]),
    )


def _uniform(
    vertices: NDArray[np.float64], faces: NDArray[np.int64], colour: Colour, emissive: bool
) -> Mesh:
    count = len(faces)
    return Mesh(
        vertices,
        faces.astype(np.int64, copy=False),
        np.broadcast_to(np.asarray(colour, dtype=float), (count, 3)),
        np.full(count, emissive),
    )


_CUBE_HIGH = _CUBE_SIGNS > 0


def boxes(
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
    colours: NDArray[np.float64],
    emissive: bool = False,
) -> Mesh:
    """Axis-aligned boxes between corners ``lo`` (B, 3) and ``hi`` (B, 3), one colour each."""
    lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
    count = len(lo)
    vertices = np.where(_CUBE_HIGH[None], hi[:, None, :], lo[:, None, :]).reshape(-1, 3)
    faces = (_CUBE_FACES[None] + 8 * np.arange(count)[:, None, None]).reshape(-1, 4)
    return Mesh(
        vertices,
        faces.astype(np.int64),
        np.repeat(np.asarray(colours, dtype=float), 6, axis=0),
        np.full(6 * count, emissive),
    )


def oriented_box(
    centre: Sequence[float],
    axes: NDArray[np.float64],
    half_extents: Sequence[float],
    colour: Colour,
    emissive: bool = False,
) -> Mesh:
    """A box around ``centre`` with unit ``axes`` (3 rows, right-handed) and half extents."""
    axes = np.asarray(axes, dtype=float)
    if np.linalg.det(axes) < 0:
        axes = axes * np.array([[1.0], [1.0], [-1.0]])
    offsets = (_CUBE_SIGNS * np.asarray(half_extents, dtype=float)) @ axes
    return _uniform(np.asarray(centre, dtype=float) + offsets, _CUBE_FACES, colour, emissive)


def box(lo: Sequence[float], hi: Sequence[float], colour: Colour, emissive: bool = False) -> Mesh:
    """An axis-aligned box between corners ``lo`` and ``hi`` (mm)."""
    lo_a, hi_a = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    return boxes(lo_a[None], hi_a[None], np.asarray([colour], dtype=float), emissive)


def beam(
    start: Sequence[float],
    end: Sequence[float],
    width_mm: float,
    thickness_mm: float,
    colour: Colour,
    side: Sequence[float] = (1.0, 0.0, 0.0),
) -> Mesh:
    """A bar from ``start`` to ``end``; ``width_mm`` is measured along ``side`` (made square)."""
    a, b = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    axis = b - a
    length = float(np.linalg.norm(axis))
    if length == 0:
        return Mesh.empty()
    axis /= length
    s = np.asarray(side, dtype=float)
    s = s - axis * (s @ axis)
    if np.linalg.norm(s) < 1e-9:
        s = np.cross(axis, [0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.array([1.0, 0, 0])
    s /= np.linalg.norm(s)
    third = np.cross(axis, s)
    return oriented_box(
        (a + b) / 2,
        np.stack([axis, s, third]),
        (length / 2, width_mm / 2, thickness_mm / 2),
        colour,
    )


def prism(
    centre: Sequence[float],
    axis: Sequence[float],
    length_mm: float,
    radius_mm: float,
    sides: int,
    colour: Colour,
    emissive: bool = False,
) -> Mesh:
    """A regular ``sides``-gon prism (stand-in for a cylinder) around ``centre`` along ``axis``."""
    a = np.asarray(axis, dtype=float)
    a /= np.linalg.norm(a)
    helper = np.array([0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(helper, a)
    u /= np.linalg.norm(u)
    w = np.cross(a, u)
    angles = np.arange(sides) * (2 * np.pi / sides)
    ring = radius_mm * (np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * w)
    c = np.asarray(centre, dtype=float)
    near, far = c - a * length_mm / 2 + ring, c + a * length_mm / 2 + ring
    vertices = np.vstack([near, far])
    i = np.arange(sides)
    j = (i + 1) % sides
    sides_q = np.stack([i, j, j + sides, i + sides], axis=1)
    pad = np.repeat(sides_q[:, -1:], sides - 4, axis=1) if sides > 4 else np.zeros((sides, 0), int)
    faces = np.vstack(
        [np.hstack([sides_q, pad])[:, :sides], i[::-1][None, :], (i + sides)[None, :]]
    )
    return _uniform(vertices, faces, colour, emissive)


def quad(corners: Sequence[Sequence[float]], colour: Colour, emissive: bool = False) -> Mesh:
    """One planar convex polygon (corners counter-clockwise seen from the side it faces)."""
    vertices = np.asarray(corners, dtype=float)
    return _uniform(vertices, np.arange(len(vertices))[None, :], colour, emissive)


def floor_rect(
    x0: float, y0: float, x1: float, y1: float, z: float, colour: Colour, emissive: bool = False
) -> Mesh:
    """A horizontal rectangle facing up at height ``z``."""
    return quad([(x0, y0, z), (x1, y0, z), (x1, y1, z), (x0, y1, z)], colour, emissive)
