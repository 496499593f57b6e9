"""The twin's renderer: meshes face outwards, the depth test decides what is seen (never the
order faces are drawn in), and pixels agree with the true cameras' projection, lens included."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from backend.domain.site import Site, parse_site
from sim.camera import PinholeCamera
from sim.effects import Realism
from sim.examples import START, typical_snapshot
from sim.layout import default_cameras
from sim.mesh import Mesh, beam, box, concat, prism
from sim.raster import Canvas
from sim.render import CameraView, Renderer
from sim.scene import (
    HOIST_BLOCK_ABOVE_HINGE_MM,
    crane_mesh,
    dynamic_scene,
    static_scene,
    steel_colour,
    workpiece_mesh,
)
from sim.state import CraneSnapshot, DoorSnapshot, ShopSnapshot, WorkpieceSnapshot

SITE_FILE = Path(__file__).resolve().parents[3] / "backend" / "sites" / "paper-shop.yaml"
RED = (0.0, 0.0, 255.0)
GREEN = (0.0, 255.0, 0.0)


@pytest.fixture(scope="module")
def site() -> Site:
    return parse_site(SITE_FILE.read_text(), str(SITE_FILE))


@pytest.fixture(scope="module")
def cameras() -> dict[str, PinholeCamera]:
    return {c.camera_id: c for c in default_cameras()}


def empty_shop(doors_open: float = 0.0) -> ShopSnapshot:
    doors = tuple(DoorSnapshot(f"door-{i}", doors_open) for i in range(1, 6))
    return ShopSnapshot(START, (), (), doors)


def hot_billet(x: float, y: float, z: float = 0.0) -> WorkpieceSnapshot:
    return WorkpieceSnapshot("WP1", x, y, z, 1500, 700, 0.0, 1150.0, "placed")


def marker(point: tuple[float, float, float], size_mm: float = 120.0) -> Mesh:
    half = size_mm / 2
    lo = tuple(c - half for c in point)
    hi = tuple(c + half for c in point)
    return box(lo, hi, (255.0, 0.0, 255.0), emissive=True)


def ahead_of(
    camera: PinholeCamera, u: float, v: float, depth_mm: float
) -> tuple[float, float, float]:
    """The floorplan point ``depth_mm`` along the pinhole ray through pixel (u, v)."""
    ray = np.linalg.inv(camera.intrinsics) @ np.array([u, v, 1.0]) * depth_mm
    x, y, z = camera.rotation.T @ (ray - camera.translation)
    return (float(x), float(y), float(z))


def camera_looking_at_origin() -> PinholeCamera:
    return PinholeCamera.looking_at("t", "longitudinal", (-10000, 0, 0.1), (0, 0, 0), 60.0)


@pytest.mark.parametrize(
    "mesh",
    [
        box((0, 0, 0), (1000, 2000, 3000), RED),
        beam((0, 0, 0), (300, -900, -1800), 180, 130, RED),
        prism((0, 0, 0), (1, 1, 0), 2000, 400, 8, RED),
        workpiece_mesh(hot_billet(0, 0)),
    ],
    ids=["box", "beam", "prism", "workpiece"],
)
def test_closed_meshes_have_outward_normals(mesh: Mesh) -> None:
    centroid = mesh.vertices.mean(axis=0)
    face_centres = mesh.vertices[mesh.faces].mean(axis=1)
    outward = np.einsum("ij,ij->i", mesh.normals(), face_centres - centroid)
    assert (outward > 0).all()


def test_a_box_in_front_hides_one_behind_whatever_the_drawing_order() -> None:
    camera = camera_looking_at_origin()
    near = box((-3000, -500, -500), (-2000, 500, 500), GREEN)
    far = box((0, -1000, -1000), (1000, 1000, 1000), RED)
    images = []
    for order in ([near, far], [far, near], [concat([far, near])]):
        canvas = Canvas(camera)
        for mesh in order:
            canvas.draw(mesh, face_haze=False)
        images.append(canvas.colour.copy())
    assert all(np.array_equal(images[0], other) for other in images[1:])
    centre = images[0][camera.height_px // 2, camera.width_px // 2]
    assert centre[1] > 100  # the near (green) box wins in the middle
    assert centre[2] == 0
    assert (images[0][..., 2] > 0).any()  # the far box shows around it


def test_depth_buffer_holds_the_nearest_surface_exactly() -> None:
    camera = camera_looking_at_origin()
    canvas = Canvas(camera)
    canvas.draw(box((0, -1000, -1000), (1000, 1000, 1000), RED), face_haze=False)
    centre = canvas.inv_depth[camera.height_px // 2, camera.width_px // 2]
    assert 1.0 / centre == pytest.approx(10000.0, rel=1e-4)  # the -x face is 10 m away


def test_a_face_crossing_the_near_plane_is_clipped_and_still_drawn() -> None:
    camera = camera_looking_at_origin()
    floor = Mesh(
        np.array(
            [[-20000, -5000, -50], [5000, -5000, -50], [5000, 5000, -50], [-20000, 5000, -50]]
        ),
        np.array([[0, 1, 2, 3]]),
        np.array([GREEN]),
        np.array([False]),
    )  # runs from behind the camera to 5 m past the origin, just below the eye
    canvas = Canvas(camera)
    assert canvas.draw(floor) == 1
    assert (canvas.colour[-1, :, 1] > 0).all()  # it reaches the bottom edge of the image


@pytest.mark.parametrize(
    "distortion",
    [(0.0, 0.0, 0.0, 0.0, 0.0), (-0.18, 0.04, 0.001, -0.0015, 0.0), (0.08, 0.0, 0.0, 0.0, 0.0)],
    ids=["pinhole", "barrel", "pincushion"],
)
@pytest.mark.parametrize("camera_id", ["c1", "c2", "c3"])
def test_a_marker_appears_where_the_true_camera_projects_it(
    site: Site,
    cameras: dict[str, PinholeCamera],
    camera_id: str,
    distortion: tuple[float, float, float, float, float],
) -> None:
    camera = replace(cameras[camera_id], distortion=distortion)
    view = CameraView(site, camera, 0, Realism.clean(), 0, static_scene(site))
    snapshot = empty_shop()
    background, _ = view.draw(snapshot, Mesh.empty())
    pixels = [(320, 240), (150, 120), (490, 120), (150, 360), (490, 360)]
    points = [ahead_of(camera, u, v, 9000.0) for u, v in pixels]
    projected, depth = camera.project(np.array(points))
    for point, (u, v), z in zip(points, projected, depth, strict=True):
        image, _ = view.draw(snapshot, marker(point, size_mm=z / 100))
        changed = np.argwhere(np.abs(image.astype(int) - background).sum(axis=2) > 60)
        centroid_v, centroid_u = changed.mean(axis=0)
        assert (centroid_u, centroid_v) == pytest.approx((u, v), abs=1.0), point


def test_a_workpiece_behind_a_closed_furnace_door_is_not_drawn(
    site: Site, cameras: dict[str, PinholeCamera]
) -> None:
    view = CameraView(site, cameras["c3"], 0, Realism.clean(), 0, static_scene(site))
    inside_furnace_3 = workpiece_mesh(hot_billet(28850, 18300))
    for doors_open, seen in [(0.0, False), (1.0, True)]:
        snapshot = empty_shop(doors_open)
        without, _ = view.draw(snapshot, Mesh.empty())
        with_billet, _ = view.draw(snapshot, inside_furnace_3)
        assert (not np.array_equal(without, with_billet)) is seen


def test_a_crane_hides_a_marker_on_the_same_line_of_sight(
    site: Site, cameras: dict[str, PinholeCamera]
) -> None:
    camera = cameras["c1"]
    crane = CraneSnapshot("crane-1", 15000, 11400, 3000, 900)
    hoist_block = np.array(crane.gripper_centre) + np.array(
        [0, 0, HOIST_BLOCK_ABOVE_HINGE_MM + 300]
    )
    ray = hoist_block - camera.centre_mm
    behind = tuple(camera.centre_mm + ray * (1 + 3000 / np.linalg.norm(ray)))
    view = CameraView(site, camera, 0, Realism.clean(), 0, static_scene(site))
    snapshot = empty_shop()
    empty, _ = view.draw(snapshot, Mesh.empty())
    alone, _ = view.draw(snapshot, marker(behind, 150))
    crane_only, _ = view.draw(snapshot, crane_mesh(site, crane))
    both, _ = view.draw(snapshot, concat([marker(behind, 150), crane_mesh(site, crane)]))
    assert not np.array_equal(alone, empty)
    assert np.array_equal(both, crane_only)


def test_hot_steel_glows_brighter_as_it_heats_and_cold_steel_does_not_glow() -> None:
    _, cold_glows = steel_colour(300.0)
    assert not cold_glows
    glow = [steel_colour(t) for t in (600.0, 800.0, 1000.0, 1200.0)]
    assert all(emissive for _, emissive in glow)
    brightness = [sum(colour) for colour, _ in glow]
    assert brightness == sorted(brightness)
    blue_share = [colour[0] / sum(colour) for colour, _ in glow]
    assert blue_share[0] < blue_share[-1]  # dull red turns yellow-white


def test_the_renderer_makes_one_frame_per_camera_and_the_same_frames_twice(site: Site) -> None:
    snapshot = typical_snapshot()
    first = Renderer(site, default_cameras(), Realism(), seed=5).render(snapshot)
    again = Renderer(site, default_cameras(), Realism(), seed=5).render(snapshot)
    assert sorted(first) == ["c1", "c2", "c3"]
    for camera_id, frame in first.items():
        assert frame.image.shape == (480, 640, 3)
        assert frame.status == "ok"
        assert np.array_equal(frame.image, again[camera_id].image)


def test_dynamic_scene_has_every_crane_and_workpiece(site: Site) -> None:
    snapshot = typical_snapshot()
    mesh = dynamic_scene(site, snapshot)
    per_crane = crane_mesh(site, snapshot.cranes[0]).face_count
    per_workpiece = workpiece_mesh(snapshot.workpieces[0]).face_count
    expected = per_crane * len(snapshot.cranes) + per_workpiece * len(snapshot.workpieces)
    assert mesh.face_count == expected
