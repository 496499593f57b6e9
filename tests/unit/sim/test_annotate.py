"""The 2-D ground truth: keypoints are the true cameras' projections of the 3-D keypoints
(shifted exactly as the vibrating image is), boxes hold them, and visibility follows COCO:
0 outside the frame, 1 hidden behind geometry, 2 visible."""

from __future__ import annotations

from dataclasses import replace
from datetime import timedelta
from pathlib import Path

import cv2
import numpy as np
import pytest

from backend.domain.site import Site, parse_site
from sim.annotate import Annotation, annotate, frame_record, occluded
from sim.camera import PinholeCamera
from sim.effects import Realism
from sim.examples import START, typical_snapshot
from sim.layout import default_cameras
from sim.render import Renderer
from sim.state import CraneSnapshot, DoorSnapshot, ShopSnapshot

SITE_FILE = Path(__file__).resolve().parents[3] / "backend" / "sites" / "paper-shop.yaml"


@pytest.fixture(scope="module")
def site() -> Site:
    return parse_site(SITE_FILE.read_text(), str(SITE_FILE))


def by_id(annotations: tuple[Annotation, ...] | list[Annotation]) -> dict[str, Annotation]:
    return {a.object_id: a for a in annotations}


def true_keypoints(site: Site, snapshot: ShopSnapshot, object_id: str) -> np.ndarray:
    for crane in snapshot.cranes:
        if crane.crane_id == object_id:
            return np.array([crane.gripper_centre, *crane.arm_tips])
    door = next(d for d in site.furnace_doors if d.id == object_id)
    return np.array([(*door.left, 0.0), (*door.right, 0.0)])


def one_crane(x: float, y: float, tip_z: float = 3000.0) -> ShopSnapshot:
    crane = CraneSnapshot("crane-1", x, y, tip_z, 1000.0)
    doors = tuple(DoorSnapshot(f"door-{i}", 0.0) for i in range(1, 6))
    return ShopSnapshot(START, (crane,), (), doors)


def box_on_the_line_of_sight(
    camera: PinholeCamera, point: np.ndarray, fraction: float, half_mm: np.ndarray | float
) -> Realism:
    """Clean realism with one occluder box centred ``fraction`` of the way from the camera to
    ``point``, ``half_mm`` its half size."""
    centre = camera.centre_mm + (point - camera.centre_mm) * fraction
    box = (tuple(centre - half_mm), tuple(centre + half_mm))
    return replace(Realism.clean(), occluders=(box,))


def test_keypoints_are_the_projections_of_the_3d_keypoints(site: Site) -> None:
    snapshot = typical_snapshot()
    frames = Renderer(site, default_cameras(), Realism.clean(), seed=1).render(snapshot)
    seen = set()
    for camera in default_cameras():
        frame = frames[camera.camera_id]
        assert frame.offset_px == (0.0, 0.0)
        for annotation in frame.annotations:
            projected, _ = camera.project(true_keypoints(site, snapshot, annotation.object_id))
            for keypoint, (u, v) in zip(annotation.keypoints, projected, strict=True):
                assert (keypoint.x_px, keypoint.y_px) == (u, v)
                if keypoint.visibility:
                    x0, y0, x1, y1 = annotation.box_px
                    assert x0 <= u <= x1
                    assert y0 - 1 <= v <= y1 + 1
            seen.add((camera.camera_id, annotation.kind))
    assert {("c1", "crane"), ("c2", "crane"), ("c1", "door"), ("c3", "crane")} <= seen


def test_with_vibration_annotations_shift_by_the_same_offset_as_the_image(site: Site) -> None:
    snapshot = typical_snapshot()
    shaky = replace(Realism.clean(), vibration_px=1.5)
    still = Renderer(site, default_cameras(), Realism.clean(), seed=3).render(snapshot)
    moved = Renderer(site, default_cameras(), shaky, seed=3).render(snapshot)
    for camera_id, frame in moved.items():
        dx, dy = frame.offset_px
        assert (dx, dy) != (0.0, 0.0)
        shift = np.array([[1, 0, dx], [0, 1, dy]], np.float32)
        expected = cv2.warpAffine(
            still[camera_id].image, shift, (640, 480), borderMode=cv2.BORDER_REPLICATE
        )
        assert np.array_equal(frame.image, expected)
        reference = by_id(still[camera_id].annotations)
        for annotation in frame.annotations:
            before = reference[annotation.object_id]
            for k, k0 in zip(annotation.keypoints, before.keypoints, strict=True):
                assert (k.x_px, k.y_px) == pytest.approx((k0.x_px + dx, k0.y_px + dy), abs=1e-9)


def test_a_keypoint_behind_an_occluder_is_marked_hidden(site: Site) -> None:
    camera = default_cameras()[0]
    snapshot = one_crane(20000, 11400)
    hinge = np.array(snapshot.cranes[0].gripper_centre)
    open_view = Renderer(site, [camera], Realism.clean()).render(snapshot)["c1"]
    blocked_realism = box_on_the_line_of_sight(camera, hinge, 0.5, 400.0)
    blocked_view = Renderer(site, [camera], blocked_realism).render(snapshot)["c1"]
    visible = by_id(open_view.annotations)["crane-1"].keypoints
    hidden = by_id(blocked_view.annotations)["crane-1"].keypoints
    assert [k.visibility for k in visible] == [2, 2, 2]
    assert hidden[0].visibility == 1  # the hinge is right behind the box
    assert [(k.x_px, k.y_px) for k in hidden] == [(k.x_px, k.y_px) for k in visible]


def test_a_crane_behind_the_forging_press_has_hidden_keypoints(site: Site) -> None:
    camera = default_cameras()[1]  # c2 at the x = 66.5 m end, looking along the yard
    press_x, press_y = 62500.0, 17150.0
    behind = one_crane(press_x - 9000, press_y + 600, tip_z=1500.0)
    frame = Renderer(site, [camera], Realism.clean()).render(behind)["c2"]
    crane = by_id(annotate(site, behind, camera, frame.depth))["crane-1"]
    assert any(k.visibility == 1 for k in crane.keypoints)


def test_keypoints_outside_the_frame_have_visibility_zero(site: Site) -> None:
    snapshot = typical_snapshot()
    frames = Renderer(site, default_cameras(), Realism.clean()).render(snapshot)
    outside = 0
    for camera in default_cameras():
        for annotation in frames[camera.camera_id].annotations:
            for k in annotation.keypoints:
                in_frame = 0 <= k.x_px < camera.width_px and 0 <= k.y_px < camera.height_px
                assert (k.visibility == 0) is not in_frame
                outside += not in_frame
            x0, y0, x1, y1 = annotation.box_px
            assert 0 <= x0 < x1 <= camera.width_px
            assert 0 <= y0 < y1 <= camera.height_px
    assert outside > 0  # c3 sees furnace doors cut by the frame edge


def test_a_crane_out_of_view_gets_no_annotation(site: Site) -> None:
    c3 = default_cameras()[2]  # looks across the yard at x = 33.5 m
    snapshot = one_crane(5000, 11400)
    assert "crane-1" not in by_id(annotate(site, snapshot, c3, None))


def test_door_keypoints_are_the_sites_floor_points_at_the_bottom_of_the_opening(
    site: Site,
) -> None:
    c1 = default_cameras()[0]
    annotations = by_id(annotate(site, typical_snapshot(), c1, None))
    door = site.furnace_doors[2]
    left, right = annotations[door.id].keypoints
    (u_l, v_l), (u_r, v_r) = c1.project(np.array([(*door.left, 0.0), (*door.right, 0.0)]))[0]
    assert (left.name, left.x_px, left.y_px) == ("left_edge", u_l, v_l)
    assert (right.name, right.x_px, right.y_px) == ("right_edge", u_r, v_r)


def test_lens_distortion_moves_the_keypoints_with_the_pixels(site: Site) -> None:
    camera = replace(default_cameras()[0], distortion=(-0.15, 0.03, 0.0, 0.0, 0.0))
    snapshot = typical_snapshot()
    frame = Renderer(site, [camera], Realism.clean()).render(snapshot)["c1"]
    crane = by_id(frame.annotations)["crane-1"]
    projected, _ = camera.project(true_keypoints(site, snapshot, "crane-1"))
    assert [(k.x_px, k.y_px) for k in crane.keypoints] == [tuple(p) for p in projected]


def test_frozen_frames_repeat_the_last_annotations_and_dropped_frames_have_none(
    site: Site,
) -> None:
    faulty = replace(Realism.clean(), dropouts=((2.0, 3.0),), frozen=((4.0, 6.0),))
    renderer = Renderer(site, default_cameras()[:1], faulty)
    frames = [
        renderer.render(typical_snapshot(START + timedelta(seconds=i), i / 20))["c1"]
        for i in range(7)
    ]
    assert [f.status for f in frames] == ["ok", "ok", "dropped", "ok", "frozen", "frozen", "ok"]
    assert frames[2].annotations == ()
    assert not frames[2].image.any()
    assert frames[4].annotations == frames[3].annotations
    assert np.array_equal(frames[5].image, frames[3].image)
    assert frames[6].annotations != frames[3].annotations


def test_a_frame_record_round_trips_its_annotations(site: Site) -> None:
    frame = Renderer(site, default_cameras()[:1], Realism.clean()).render(typical_snapshot())["c1"]
    record = frame_record(0, frame.time, frame.status, frame.offset_px, frame.annotations)
    assert record["time"] == "2024-10-01T06:00:00.000Z"
    restored = tuple(Annotation.from_json(a) for a in record["annotations"])
    assert [a.object_id for a in restored] == [a.object_id for a in frame.annotations]
    for a, b in zip(restored, frame.annotations, strict=True):
        assert [k.visibility for k in a.keypoints] == [k.visibility for k in b.keypoints]
        assert a.box_px == pytest.approx(b.box_px, abs=0.01)
        if b.kind == "crane":
            assert b.visible_box_px is not None
            assert a.visible_box_px == pytest.approx(b.visible_box_px, abs=0.01)
        else:
            assert a.visible_box_px is None


def test_an_annotation_written_before_visible_boxes_reads_without_one() -> None:
    old = {"class": "crane", "id": "crane-1", "box": [1, 2, 30, 40], "keypoints": []}
    annotation = Annotation.from_json(old)
    assert annotation.visible_box_px is None
    assert not annotation.nothing_shown
    assert annotation.labelled_box("visible") == (1.0, 2.0, 30.0, 40.0)


@pytest.mark.parametrize(
    "distortion", [(0.0, 0.0, 0.0, 0.0, 0.0), (-0.15, 0.03, 0.0, 0.0, 0.0)], ids=["pinhole", "lens"]
)
def test_a_crane_in_plain_view_has_a_visible_box_within_a_pixel_of_its_projected_box(
    site: Site, distortion: tuple[float, float, float, float, float]
) -> None:
    camera = replace(default_cameras()[0], distortion=distortion)
    frame = Renderer(site, [camera], Realism.clean()).render(one_crane(20000, 11400))["c1"]
    crane = by_id(frame.annotations)["crane-1"]
    assert crane.visible_box_px is not None
    assert crane.visible_box_px == pytest.approx(crane.box_px, abs=1.0)
    assert crane.labelled_box("visible") == crane.visible_box_px
    assert crane.labelled_box() == crane.box_px


def test_the_visible_box_leaves_out_what_an_occluder_hides(site: Site) -> None:
    camera = default_cameras()[0]
    snapshot = one_crane(20000, 11400)
    crane = snapshot.cranes[0]
    # a box hiding the hoist block and the top of the shaft, not the hinge or the arms
    hinge = np.array(crane.gripper_centre)
    block = hinge + np.array([0.0, 0.0, 1500.0])
    realism = box_on_the_line_of_sight(camera, block, 0.5, np.array([300.0, 300.0, 250.0]))
    shown = by_id(Renderer(site, [camera], realism).render(snapshot)["c1"].annotations)["crane-1"]
    assert [k.visibility for k in shown.keypoints] == [2, 2, 2]
    assert shown.visible_box_px is not None
    x0, y0, x1, y1 = shown.box_px
    v0, w0, v1, w1 = shown.visible_box_px
    assert w0 > y0 + 3  # the top is hidden
    assert (v0, v1, w1) == pytest.approx((x0, x1, y1), abs=1.0)  # the rest is not


def test_a_crane_no_pixel_shows_has_no_visible_box(site: Site) -> None:
    camera = default_cameras()[0]
    snapshot = one_crane(20000, 11400)
    hinge = np.array(snapshot.cranes[0].gripper_centre)
    realism = box_on_the_line_of_sight(camera, hinge, 0.3, 3000.0)
    frame = Renderer(site, [camera], realism).render(snapshot)["c1"]
    crane = by_id(frame.annotations)["crane-1"]
    assert crane.nothing_shown
    assert crane.visible_box_px is None
    assert crane.labelled_box("visible") is None
    assert crane.labelled_box() == crane.box_px
    restored = Annotation.from_json(crane.to_json())
    assert (restored.nothing_shown, restored.visible_box_px) == (True, None)
    assert not by_id(annotate(site, snapshot, camera, None))["crane-1"].nothing_shown


def test_the_visible_box_shifts_with_the_vibration(site: Site) -> None:
    snapshot = typical_snapshot()
    shaky = replace(Realism.clean(), vibration_px=1.5)
    still = Renderer(site, default_cameras(), Realism.clean(), seed=3).render(snapshot)
    moved = Renderer(site, default_cameras(), shaky, seed=3).render(snapshot)
    checked = 0
    for camera in default_cameras():
        frame = moved[camera.camera_id]
        dx, dy = frame.offset_px
        reference = by_id(still[camera.camera_id].annotations)
        for annotation in frame.annotations:
            before = reference[annotation.object_id].visible_box_px
            if annotation.visible_box_px is None or before is None:
                continue
            inside = before[0] >= 2 and before[2] <= camera.width_px - 2
            if not inside:
                continue  # clipping at the frame's edge breaks the plain shift
            expected = (before[0] + dx, before[1] + dy, before[2] + dx, before[3] + dy)
            assert annotation.visible_box_px == pytest.approx(expected, abs=1e-9)
            checked += 1
    assert checked >= 3


def test_pinhole_camera_fixture_is_the_paper_layout() -> None:
    c1, c2, c3 = default_cameras()
    assert isinstance(c1, PinholeCamera)
    assert [c.role for c in (c1, c2, c3)] == ["longitudinal", "longitudinal", "transverse"]
    assert tuple(c3.centre_mm) == pytest.approx((33500, 300, 12000))


@pytest.mark.parametrize(
    ("visibilities", "expected"),
    [
        ((1, 1, 1), True),  # all in the frame and all hidden: nothing of it is seen
        ((1, 0, 1), True),  # the keypoints in the frame are all hidden
        ((1, 2, 1), False),  # one visible keypoint is enough
        ((2, 2, 2), False),
        ((0, 0, 0), False),  # all outside the frame: the box edge in it is all there is to see
        ((0, 0), False),
    ],
)
def test_an_object_is_occluded_when_every_keypoint_in_the_frame_is_hidden(
    visibilities: tuple[int, ...], expected: bool
) -> None:
    assert occluded(visibilities) is expected
