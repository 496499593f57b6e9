"""The site file (DESIGN.md principle 5): the shipped paper shop, geometry, and errors that point.

Every bad site must fail with a message that names the source, the line and the field path, so
a process engineer can fix the file without reading a traceback.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import ValidationError

from backend.domain.site import (
    Camera,
    Point2,
    Site,
    SiteError,
    parse_site,
    point_in_polygon,
    polygon_area,
)
from backend.sites import DEFAULT_SITE_NAME, default_site, load_site

# A small, valid site. The bad-input cases below each change one line of it.
SMALL_SITE = """\
name: Test shop
floorplan: {width_mm: 10000, depth_mm: 5000, height_mm: 8000}
regions:
  - {name: yard, kind: yard, polygon: [[0, 0], [10000, 0], [10000, 5000], [0, 5000]]}
  - {name: furnace-1, kind: furnace, polygon: [[0, 3000], [3000, 3000], [3000, 5000], [0, 5000]]}
  - {name: exit, kind: exit, polygon: [[9000, 0], [10000, 0], [10000, 1000], [9000, 1000]]}
cameras:
  - id: c1
    role: longitudinal
    source: rtsp://admin:hunter2@10.0.0.5/stream1
    frame_width_px: 640
    frame_height_px: 480
    fps: 1
    homography: [[10, 0, 0], [0, 10, 0], [0, 0, 1]]
    vertical_displacement: [0, 0.01]
  - id: c2
    role: transverse
    frame_width_px: 640
    frame_height_px: 480
    fps: 1
    homography: [[0, 10, 0], [10, 0, 0], [0, 0, 1]]
    vertical_displacement: [0.01, 0]
cranes:
  - {id: crane-1, name: Crane 1, rail: bay-1}
furnace_doors:
  - {id: door-1, furnace: furnace-1, left: [500, 3000], right: [2500, 3000], height_mm: 2000}
thresholds: {theta_mm: 800, delta_mm: 800}
"""
SECRET_SOURCE = "rtsp://admin:hunter2@10.0.0.5/stream1"


def line_of(text: str, needle: str, occurrence: int = 1) -> int:
    """The 1-based number of the line holding the ``occurrence``-th ``needle``."""
    numbers = [n for n, line in enumerate(text.splitlines(), start=1) if needle in line]
    return numbers[occurrence - 1]


def edited(old: str, new: str, occurrence: int = 1) -> str:
    """SMALL_SITE with the ``occurrence``-th ``old`` replaced by ``new``."""
    parts = SMALL_SITE.split(old)
    assert len(parts) > occurrence, f"{old!r} occurs fewer than {occurrence} times"
    return old.join(parts[:occurrence]) + new + old.join(parts[occurrence:])


def site_error(text: str, source: str = "site.yaml") -> str:
    with pytest.raises(SiteError) as caught:
        parse_site(text, source=source)
    return str(caught.value)


# --- The shipped default site --------------------------------------------------------------------


def test_small_site_is_valid() -> None:
    site = parse_site(SMALL_SITE)
    assert site.name == "Test shop"
    assert site.crane_ids == ("crane-1",)


def test_default_site_is_the_papers_shop() -> None:
    site = default_site()
    assert (site.floorplan.width_mm, site.floorplan.depth_mm, site.floorplan.height_mm) == (
        67_000,
        22_800,
        18_600,
    )
    assert site.thresholds.theta_mm == 800
    assert site.thresholds.delta_mm == 800
    assert site.thresholds.handling_height_mm == 1500  # the gripper comes down to handle
    # out of sight, a handling happens late in the stretch: the tongs work first
    assert (site.thresholds.grasp_at, site.thresholds.release_at) == (0.65, 0.58)
    assert {(c.travel_height_mm, c.max_height_mm) for c in site.cranes} == {(1800, 4500)}
    assert {c.tong_length_mm for c in site.cranes} == {1800}  # the twin's tongs
    assert site.localization is None
    assert site.floor_model_name == "projective", "every camera of the default site has its P"
    assert site.cranes_along_x() == {"bay-1": ("crane-2", "crane-1")}


def test_default_site_has_c1_c2_longitudinal_and_c3_transverse_at_one_fps() -> None:
    cameras = default_site().cameras
    assert {c.id: c.role for c in cameras} == {
        "c1": "longitudinal",
        "c2": "longitudinal",
        "c3": "transverse",
    }
    assert {c.fps for c in cameras} == {1.0}


def test_default_site_has_two_cranes() -> None:
    assert default_site().crane_ids == ("crane-1", "crane-2")


def test_default_site_has_five_furnaces_a_forging_station_an_exit_and_the_yard() -> None:
    kinds = [region.kind for region in default_site().regions]
    assert sorted(kinds) == sorted(["yard", *["furnace"] * 5, "forging", "exit"])


@pytest.mark.parametrize("number", [1, 2, 3, 4, 5])
def test_each_furnace_has_the_papers_footprint_and_a_door_on_its_edge(number: int) -> None:
    site = default_site()
    (furnace,) = [r for r in site.regions if r.name == f"furnace-{number}"]
    assert furnace.kind == "furnace"
    assert furnace.area_mm2 == pytest.approx(11_100 * 5_800)
    (door,) = [d for d in site.furnace_doors if d.furnace == furnace.name]
    assert furnace.contains(*door.left)
    assert furnace.contains(*door.right)


def test_default_site_is_loaded_once() -> None:
    assert default_site() is default_site()


def test_the_shipped_file_loads_through_load_site_too() -> None:
    path = Path(__file__).parents[2] / "backend" / "sites" / DEFAULT_SITE_NAME
    assert load_site(path) == default_site()


@pytest.mark.parametrize("camera_id", ["c1", "c2", "c3"])
def test_homography_maps_the_image_centre_into_the_floorplan(camera_id: str) -> None:
    site = default_site()
    camera = site.camera(camera_id)
    u, v = camera.frame_width_px / 2, camera.frame_height_px / 2
    x, y, w = camera.homography_matrix @ np.array([u, v, 1.0])
    assert w != 0
    x, y = x / w, y / w
    assert 0 <= x <= site.floorplan.width_mm
    assert 0 <= y <= site.floorplan.depth_mm
    assert site.region_at(x, y) is not None


def test_camera_lookup_by_id() -> None:
    site = default_site()
    assert site.camera("c3").role == "transverse"
    with pytest.raises(KeyError, match="c9"):
        site.camera("c9")


# --- Regions -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("x", "y", "expected"),
    [
        (1_000, 1_000, "yard"),
        (6_000, 20_000, "furnace-1"),
        (52_000, 22_800, "furnace-5"),
        (500, 17_000, "furnace-1"),
        (11_750, 20_000, "yard"),
        (62_000, 17_000, "forging"),
        (60_000, 2_000, "exit"),
        (67_000, 0, "exit"),
        (0, 0, "yard"),
        (67_000, 22_800, "yard"),
        (-1, 1_000, None),
        (67_001, 1_000, None),
        (30_000, 22_801, None),
        (-1e9, -1e9, None),
    ],
    ids=[
        "open-yard",
        "inside-a-furnace",
        "furnace-on-the-yard-wall",
        "furnace-corner",
        "gap-between-furnaces",
        "forging-station",
        "exit-bay",
        "exit-corner-on-the-yard-corner",
        "yard-corner",
        "far-yard-corner",
        "west-of-the-yard",
        "east-of-the-yard",
        "north-of-the-yard",
        "far-away",
    ],
)
def test_region_at_picks_the_smallest_containing_region(
    x: float, y: float, expected: str | None
) -> None:
    region = default_site().region_at(x, y)
    assert (region.name if region is not None else None) == expected


@pytest.mark.parametrize(
    ("x", "y", "distance"),
    [
        (28_000.0, 20_000.0, 0.0),  # inside furnace-3
        (28_000.0, 17_000.0, 0.0),  # on its door line
        (28_000.0, 15_500.0, 1_500.0),  # before the door
        (35_400.0, 17_000.0, 1_000.0),  # beside its corner, in the gap to furnace-4
        (35_400.0, 16_000.0, 2**0.5 * 1_000.0),  # off the corner, diagonally
    ],
)
def test_a_regions_distance_is_zero_inside_and_to_its_nearest_edge_outside(
    x: float, y: float, distance: float
) -> None:
    (furnace,) = (r for r in default_site().regions if r.name == "furnace-3")
    assert furnace.distance_mm(x, y) == pytest.approx(distance)


@pytest.mark.parametrize(
    ("x", "y", "reached"),
    [
        (28_000.0, 15_500.0, "furnace-3"),  # 1.5 m before its door
        (28_000.0, 14_900.0, None),  # 2.1 m before it: out of reach
        (35_000.0, 16_500.0, "furnace-4"),  # before the gap, nearer furnace-4's corner
        (60_000.0, 13_000.0, "forging"),  # inside the forging station
        (30_000.0, 8_000.0, None),  # the middle of the yard
    ],
)
def test_a_crane_reaches_into_the_nearest_furnace_station_or_exit_within_reach(
    x: float, y: float, reached: str | None
) -> None:
    region = default_site().reached_into(x, y)
    assert (region.name if region is not None else None) == reached


def test_a_reach_point_is_at_the_bridge_on_the_hearth_and_within_the_region() -> None:
    # furnace-3: x 23.3-34.4 m, door line at y = 17 m, 5.8 m deep, hearth 2.5 m past the door
    (furnace,) = (r for r in default_site().regions if r.name == "furnace-3")
    assert furnace.reach_depth_mm == 2_500.0
    assert furnace.reach_point(28_000.0, 15_800.0) == (28_000.0, 19_500.0)
    assert furnace.reach_point(35_000.0, 15_800.0) == (34_400.0, 19_500.0)
    # the bridge's x it reaches in from: its own within the span, else the nearer end
    assert [furnace.front_x(x) for x in (20_000.0, 28_000.0, 35_000.0)] == [
        23_300.0,
        28_000.0,
        34_400.0,
    ]


def test_a_reach_point_is_half_way_in_without_a_reach_depth_and_never_past_the_far_edge() -> None:
    (furnace,) = (r for r in default_site().regions if r.name == "furnace-3")
    middle = furnace.model_copy(update={"reach_depth_mm": None})
    assert middle.reach_point(28_000.0, 15_800.0) == (28_000.0, 19_900.0)
    deep = furnace.model_copy(update={"reach_depth_mm": 9_000.0})
    assert deep.reach_point(28_000.0, 15_800.0) == (28_000.0, 22_800.0)
    # reached from beyond the region (a furnace on the near wall): measured from that edge
    assert furnace.reach_point(28_000.0, 24_000.0) == (28_000.0, 20_300.0)


def test_a_region_with_a_handling_point_is_handled_there_wherever_the_bridge_stood() -> None:
    # the paper shop's press: one anvil, surveyed, where one far view puts the crane metres off
    (press,) = (r for r in default_site().regions if r.name == "forging")
    assert press.handling_point == (60_000.0, 17_150.0)
    assert press.reach_point(57_200.0, 15_800.0) == (60_000.0, 17_150.0)
    assert press.reach_point(63_900.0, 16_400.0) == (60_000.0, 17_150.0)


def test_a_handling_point_outside_its_region_is_refused_with_the_region_named() -> None:
    edited = SMALL_SITE.replace("kind: furnace,", "kind: furnace, handling_point: [5000, 4000],", 1)
    with pytest.raises(SiteError, match=r"handling_point \(5000, 4000\) lies outside .*furnace-1"):
        parse_site(edited)
    inside = SMALL_SITE.replace("kind: furnace,", "kind: furnace, handling_point: [1500, 4000],", 1)
    (furnace,) = (r for r in parse_site(inside).regions if r.name == "furnace-1")
    assert furnace.reach_point(2_900.0, 2_000.0) == (1_500.0, 4_000.0)


def test_a_share_of_the_hidden_stretch_outside_it_is_refused_with_its_field_named() -> None:
    with pytest.raises(SiteError, match=r"thresholds\.grasp_at"):
        parse_site(SMALL_SITE.replace("delta_mm: 800}", "delta_mm: 800, grasp_at: 1.2}"))


def test_a_camera_frames_what_lies_before_it_inside_its_frame_and_nothing_behind_it() -> None:
    c1 = default_site().camera("c1")  # at x 0.5 m, 12 m up, looking along the yard
    assert c1.frames(30_000.0, 11_400.0, 1_800.0) is True
    assert c1.frames(-5_000.0, 11_400.0, 1_800.0) is False  # behind it
    assert c1.frames(2_000.0, 11_400.0, 0.0) is False  # below its frame, at its feet
    assert c1.frames(60_000.0, 11_400.0, 1_800.0) is True  # at the press, 60 m off
    # 9.5 m along, the point is 13 px above the frame's bottom edge (row 467 of 480): framed,
    # but not at least 16 px inside
    assert c1.frames(9_500.0, 11_400.0, 1_800.0) is True
    assert c1.frames(9_500.0, 11_400.0, 1_800.0, margin_px=16.0) is False


def test_the_cameras_framing_a_point_are_named_and_without_projections_nothing_is_said() -> None:
    site = default_site()
    assert site.cameras_framing(60_000.0, 16_500.0, 1_800.0) == frozenset({"c1"})  # the press
    assert site.cameras_framing(50_000.0, 16_500.0, 1_800.0) == frozenset({"c1", "c2", "c3"})
    small = parse_site(SMALL_SITE)  # eq. 2 only: no camera says what it frames
    assert small.camera("c1").frames(1_000.0, 1_000.0, 0.0) is None
    assert small.cameras_framing(1_000.0, 1_000.0, 0.0) is None


def test_a_reach_in_slide_without_the_reach_in_rule_is_refused() -> None:
    with pytest.raises(SiteError, match="reach_in_slide_mm needs reach_in_min_s"):
        parse_site(SMALL_SITE.replace("delta_mm: 800}", "delta_mm: 800, reach_in_slide_mm: 5000}"))


def test_a_region_refuses_a_reach_depth_that_is_not_positive() -> None:
    with pytest.raises(SiteError, match="reach_depth_mm"):
        parse_site(SMALL_SITE.replace("kind: furnace,", "kind: furnace, reach_depth_mm: 0,", 1))


def test_region_at_prefers_the_smaller_region_whatever_the_order() -> None:
    reordered = edited(
        "  - {name: yard, kind: yard, polygon: [[0, 0], [10000, 0], [10000, 5000], [0, 5000]]}\n",
        "",
    ).replace(
        "cameras:\n",
        "  - {name: yard, kind: yard, polygon: [[0, 0], [10000, 0], [10000, 5000], [0, 5000]]}\n"
        "cameras:\n",
    )
    site = parse_site(reordered)
    assert site.regions[-1].name == "yard"
    furnace = site.region_at(1000, 4000)
    assert furnace is not None
    assert furnace.name == "furnace-1"


SQUARE: list[Point2] = [(0, 0), (10, 0), (10, 10), (0, 10)]
# A U open at the top: two arms (x 0..10 and 20..30) on a base (y 0..10), the notch between.
U_SHAPE: list[Point2] = [(0, 0), (30, 0), (30, 30), (20, 30), (20, 10), (10, 10), (10, 30), (0, 30)]
TRIANGLE: list[Point2] = [(0, 0), (10, 0), (5, 10)]


@pytest.mark.parametrize(
    ("polygon", "x", "y", "inside"),
    [
        ([], 0, 0, False),
        (SQUARE, 5, 5, True),
        (SQUARE, 15, 5, False),
        (SQUARE, -5, 5, False),
        (SQUARE, 5, 0, True),
        (SQUARE, 10, 5, True),
        (SQUARE, 0, 0, True),
        (SQUARE, 10, 10, True),
        (SQUARE, 10.001, 5, False),
        (SQUARE, 5, -0.001, False),
        (SQUARE, -1, 10, False),
        (SQUARE, -1, 0, False),
        (SQUARE[::-1], 5, 5, True),
        (SQUARE[::-1], 15, 5, False),
        (U_SHAPE, 5, 20, True),
        (U_SHAPE, 25, 20, True),
        (U_SHAPE, 15, 20, False),
        (U_SHAPE, 15, 5, True),
        (U_SHAPE, 15, 10, True),
        (U_SHAPE, 20, 10, True),
        (U_SHAPE, 15, 30, False),
        (U_SHAPE, 5, 10, True),
        (U_SHAPE, 25, 10, True),
        (U_SHAPE, -5, 30, False),
        (U_SHAPE, 35, 10, False),
        (TRIANGLE, 5, 5, True),
        (TRIANGLE, 5, 10, True),
        (TRIANGLE, 2.5, 5, True),
        (TRIANGLE, 1, 9, False),
        (TRIANGLE, 5, 10.001, False),
    ],
    ids=[
        "empty-polygon",
        "square-centre",
        "square-right-of",
        "square-left-of",
        "square-bottom-edge",
        "square-right-edge",
        "square-vertex-origin",
        "square-vertex-far",
        "square-just-outside-right",
        "square-just-below",
        "square-ray-through-top-vertices",
        "square-ray-through-bottom-vertices",
        "clockwise-square-centre",
        "clockwise-square-outside",
        "u-left-arm",
        "u-right-arm",
        "u-notch",
        "u-base",
        "u-notch-floor-edge",
        "u-notch-inner-vertex",
        "u-notch-mouth",
        "u-left-arm-level-with-notch-floor",
        "u-right-arm-level-with-notch-floor",
        "u-ray-through-both-arm-tops",
        "u-right-of-level-with-notch-floor",
        "triangle-inside",
        "triangle-apex",
        "triangle-slanted-edge",
        "triangle-beside-slanted-edge",
        "triangle-above-apex",
    ],
)
def test_point_in_polygon_counts_edges_and_vertices_as_inside(
    polygon: list[Point2], x: float, y: float, inside: bool
) -> None:
    assert point_in_polygon(x, y, polygon) is inside


coordinates = st.integers(min_value=-100_000, max_value=100_000)


@given(coordinates, coordinates, coordinates, coordinates, coordinates, coordinates)
def test_point_in_polygon_agrees_with_a_rectangle_test(
    xa: int, xb: int, ya: int, yb: int, x: int, y: int
) -> None:
    x0, x1 = sorted((xa, xb))
    y0, y1 = sorted((ya, yb))
    rectangle: list[Point2] = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    expected = x0 <= x <= x1 and y0 <= y <= y1
    assert point_in_polygon(x, y, rectangle) is expected
    assert point_in_polygon(x, y, rectangle[::-1]) is expected


@given(coordinates, coordinates, coordinates, coordinates)
def test_polygon_area_is_signed_by_orientation(xa: int, xb: int, ya: int, yb: int) -> None:
    x0, x1 = sorted((xa, xb))
    y0, y1 = sorted((ya, yb))
    counter_clockwise: list[Point2] = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    assert polygon_area(counter_clockwise) == (x1 - x0) * (y1 - y0)
    assert polygon_area(counter_clockwise[::-1]) == -(x1 - x0) * (y1 - y0)


@pytest.mark.parametrize(
    ("polygon", "area"),
    [([], 0.0), (SQUARE, 100.0), (U_SHAPE, 700.0), (TRIANGLE, 50.0)],
    ids=["empty", "square", "u-shape", "triangle"],
)
def test_polygon_area_by_the_shoelace_formula(polygon: list[Point2], area: float) -> None:
    assert polygon_area(polygon) == area


# --- Camera sources are secrets ------------------------------------------------------------------


def test_camera_source_is_hidden_from_repr_str_and_dumps() -> None:
    site = parse_site(SMALL_SITE)
    camera = site.camera("c1")
    for text in (repr(site), str(site), repr(camera), str(camera), site.model_dump_json()):
        assert "hunter2" not in text
        assert "10.0.0.5" not in text


def test_camera_source_is_redacted_in_the_public_view() -> None:
    view = parse_site(SMALL_SITE).public_view()
    assert "hunter2" not in json.dumps(view)
    assert [c["source"] for c in view["cameras"]] == ["redacted", None]
    assert view["cameras"][0]["id"] == "c1"
    assert view["thresholds"] == {
        "theta_mm": 800.0,
        "delta_mm": 800.0,
        "handling_height_mm": None,
        "stillness_median_fixes": 5,
        "min_handling_s": 8.0,
        "reach_in_min_s": None,
        "reach_in_max_s": None,
        "reach_in_slide_mm": None,
        "grasp_at": 0.5,
        "release_at": 0.5,
    }


def test_camera_source_is_available_to_the_code_that_opens_the_stream() -> None:
    source = parse_site(SMALL_SITE).camera("c1").source
    assert source is not None
    assert source.get_secret_value() == SECRET_SOURCE
    assert parse_site(SMALL_SITE).camera("c2").source is None


def test_site_models_are_frozen() -> None:
    site = parse_site(SMALL_SITE)
    with pytest.raises(ValidationError, match="frozen"):
        setattr(site, "name", "Other shop")  # noqa: B010 (mypy knows it is read-only)
    camera: Camera = site.cameras[0]
    with pytest.raises(ValidationError, match="frozen"):
        setattr(camera, "fps", 25)  # noqa: B010


# --- Bad site files ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "line", "path", "problem"),
    [
        (
            edited(
                "thresholds: {theta_mm: 800, delta_mm: 800}",
                "thresholds: {theta_mm: 800, delta_mn: 800}",
            ),
            line_of(SMALL_SITE, "thresholds:"),
            "thresholds.delta_mn",
            "unknown field",
        ),
        (
            edited("thresholds: {theta_mm: 800, delta_mm: 800}", "thresholds:\n  theta_mm: 800"),
            line_of(SMALL_SITE, "thresholds:"),
            "thresholds.delta_mm",
            "Field required",
        ),
        (
            edited("delta_mm: 800}", "delta_mm: 800, handling_height_mm: 0}"),
            line_of(SMALL_SITE, "thresholds:"),
            "thresholds.handling_height_mm",
            "greater than 0",
        ),
        (
            edited("    fps: 1\n", "    fps: 1\n    zoom: 2\n"),
            line_of(SMALL_SITE, "fps: 1") + 1,
            "cameras[0].zoom",
            "unknown field",
        ),
        (
            edited("[[10, 0, 0], [0, 10, 0], [0, 0, 1]]", "[[10, 0, 0], [0, 0, 0], [0, 0, 1]]"),
            line_of(SMALL_SITE, "homography:"),
            "cameras[0].homography",
            "singular",
        ),
        (
            edited("[[0, 10, 0], [10, 0, 0], [0, 0, 1]]", "[[0, 10, 0], [0, 20, 0], [0, 0, 1]]"),
            line_of(SMALL_SITE, "homography:", occurrence=2),
            "cameras[1].homography",
            "singular",
        ),
        (
            edited("[[10, 0, 0], [0, 10, 0], [0, 0, 1]]", "[[10, 0, 0], [0, 10, 0]]"),
            line_of(SMALL_SITE, "homography:"),
            "cameras[0].homography",
            "at least 3 items",
        ),
        (
            edited("[[0, 3000], [3000, 3000]", "[[-1, 3000], [3000, 3000]"),
            line_of(SMALL_SITE, "name: furnace-1"),
            "regions[1].polygon[0]",
            "vertex (-1, 3000) of region 'furnace-1' lies outside the floorplan",
        ),
        (
            edited("[10000, 1000], [9000, 1000]", "[10000, 1000], [9000, 5001]"),
            line_of(SMALL_SITE, "name: exit"),
            "regions[2].polygon[3]",
            "lies outside the floorplan 0..10000 x 0..5000 mm",
        ),
        (
            edited(
                "[[0, 3000], [3000, 3000], [3000, 5000], [0, 5000]]", "[[0, 0], [5, 5], [9, 9]]"
            ),
            line_of(SMALL_SITE, "name: furnace-1"),
            "regions[1].polygon",
            "no area",
        ),
        (
            edited("role: transverse", "role: longitudinal"),
            line_of(SMALL_SITE, "cameras:"),
            "cameras",
            "need at least one longitudinal and one transverse camera",
        ),
        (
            edited("role: longitudinal", "role: transverse"),
            line_of(SMALL_SITE, "cameras:"),
            "cameras",
            "found only transverse",
        ),
        (
            edited("role: transverse", "role: diagonal"),
            line_of(SMALL_SITE, "role: transverse"),
            "cameras[1].role",
            "Input should be 'longitudinal' or 'transverse'",
        ),
        (
            edited("  - id: c2", "  - id: c1"),
            line_of(SMALL_SITE, "- id: c2"),
            "cameras[1].id",
            "duplicate id 'c1' (also cameras[0])",
        ),
        (
            edited("{name: exit,", "{name: yard,"),
            line_of(SMALL_SITE, "name: exit"),
            "regions[2].name",
            "duplicate name 'yard'",
        ),
        (
            edited("furnace: furnace-1", "furnace: furnace-9"),
            line_of(SMALL_SITE, "furnace: furnace-1"),
            "furnace_doors[0].furnace",
            "names no furnace region: 'furnace-9'",
        ),
        (
            edited("furnace: furnace-1", "furnace: exit"),
            line_of(SMALL_SITE, "furnace: furnace-1"),
            "furnace_doors[0].furnace",
            "names no furnace region: 'exit'",
        ),
        (
            edited("width_mm: 10000", "width_mm: -10000"),
            line_of(SMALL_SITE, "floorplan:"),
            "floorplan.width_mm",
            "greater than 0",
        ),
        (
            edited("theta_mm: 800", "theta_mm: .nan"),
            line_of(SMALL_SITE, "thresholds:"),
            "thresholds.theta_mm",
            "finite number",
        ),
        (
            edited("cranes:\n  - {id: crane-1, name: Crane 1, rail: bay-1}\n", "cranes: []\n"),
            line_of(SMALL_SITE, "cranes:"),
            "cranes",
            "at least 1 item",
        ),
        (
            edited("rail: bay-1}", "rail: bay-1, tong_length_mm: 0}"),
            line_of(SMALL_SITE, "id: crane-1"),
            "cranes[0].tong_length_mm",
            "greater than 0",
        ),
        (
            edited("{id: crane-1,", "{id: crane 1,"),
            line_of(SMALL_SITE, "id: crane-1"),
            "cranes[0].id",
            "String should match pattern",
        ),
        (
            edited("thresholds: {theta_mm: 800, delta_mm: 800}\n", ""),
            1,
            "thresholds",
            "Field required",
        ),
        (
            SMALL_SITE + "thresholds: {theta_mm: 500, delta_mm: 500}\n",
            len(SMALL_SITE.splitlines()) + 1,
            "thresholds",
            "duplicate key",
        ),
        (
            edited("    fps: 1\n", "    fps: 1\n    fps: 25\n"),
            line_of(SMALL_SITE, "fps: 1") + 1,
            "cameras[0].fps",
            "duplicate key",
        ),
        (
            SMALL_SITE + "time_zone: Europe/Atlantis\n",
            len(SMALL_SITE.splitlines()) + 1,
            "time_zone",
            "unknown time zone 'Europe/Atlantis'",
        ),
        (
            SMALL_SITE + "shifts: '06:00,25:00'\n",
            len(SMALL_SITE.splitlines()) + 1,
            "shifts",
            "25:00",
        ),
    ],
    ids=[
        "typo-in-a-key",
        "missing-field",
        "handling-height-not-positive",
        "unknown-camera-field",
        "singular-homography-zero-row",
        "singular-homography-dependent-rows",
        "homography-not-3x3",
        "region-vertex-outside-the-floorplan",
        "region-vertex-beyond-the-depth",
        "region-without-area",
        "only-longitudinal-cameras",
        "only-transverse-cameras",
        "unknown-camera-role",
        "duplicate-camera-id",
        "duplicate-region-name",
        "door-names-a-missing-furnace",
        "door-names-a-region-that-is-no-furnace",
        "negative-extent",
        "nan-threshold",
        "no-cranes",
        "tong-length-zero",
        "bad-crane-id",
        "missing-section",
        "duplicate-top-level-key",
        "duplicate-nested-key",
        "unknown-time-zone",
        "bad-shift-start",
    ],
)
def test_a_bad_site_names_source_line_field_and_problem(
    text: str, line: int, path: str, problem: str
) -> None:
    message = site_error(text)
    assert re.search(
        rf"^site\.yaml:{line}: {re.escape(path)}: .*{re.escape(problem)}", message, re.M
    ), message


def test_a_typo_reports_the_unknown_field_and_the_field_it_leaves_missing() -> None:
    text = edited(
        "thresholds: {theta_mm: 800, delta_mm: 800}", "thresholds: {theta_mm: 800, delta_mn: 800}"
    )
    line = line_of(SMALL_SITE, "thresholds:")
    assert site_error(text).splitlines() == [
        f"site.yaml:{line}: thresholds.delta_mm: Field required",
        f"site.yaml:{line}: thresholds.delta_mn: unknown field (check its spelling)",
    ]


def test_a_typo_on_its_own_line_names_that_line() -> None:
    text = edited(
        "thresholds: {theta_mm: 800, delta_mm: 800}",
        "thresholds:\n  theta_mm: 800\n  delta_mn: 800",
    )
    line = line_of(SMALL_SITE, "thresholds:") + 2
    assert f"site.yaml:{line}: thresholds.delta_mn: unknown field" in site_error(text)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("name: [unclosed\nfloorplan: {}\n", r"^site\.yaml:2: not valid YAML: "),
        ("name: x\n  bad indent: 1\n", r"^site\.yaml:2: not valid YAML: "),
        ("name: x\nregions: [1, 2\n", r"^site\.yaml:3: not valid YAML: "),
        ("name: 'open\n", r"^site\.yaml:2: not valid YAML: "),
        ("\tname: x\n", r"^site\.yaml:1: not valid YAML: "),
        ("", r"^site\.yaml: a site file must be a YAML mapping at the top level$"),
        ("# only a comment\n", r"^site\.yaml: a site file must be a YAML mapping"),
        ("- c1\n- c2\n", r"^site\.yaml: a site file must be a YAML mapping"),
        ("just words\n", r"^site\.yaml: a site file must be a YAML mapping"),
        ("42\n", r"^site\.yaml: a site file must be a YAML mapping"),
        ("name: a\n---\nname: b\n", r"^site\.yaml:2: not valid YAML: .*another document"),
        ("name: *shop\n", r"^site\.yaml:1: not valid YAML: found undefined alias 'shop'"),
        (
            "name: !!python/object/apply:os.system [ls]\n",
            r"^site\.yaml:1: not valid YAML: could not determine a constructor",
        ),
    ],
    ids=[
        "unclosed-flow-sequence",
        "bad-indentation",
        "unclosed-list-at-end",
        "unclosed-quote",
        "tab-indentation",
        "empty-file",
        "only-comments",
        "top-level-list",
        "top-level-scalar",
        "top-level-number",
        "two-documents",
        "undefined-alias",
        "python-object-tag-is-refused",
    ],
)
def test_a_file_that_is_no_yaml_mapping_is_named(text: str, expected: str) -> None:
    assert re.search(expected, site_error(text)), site_error(text)


def test_the_source_named_in_errors_defaults_to_a_placeholder() -> None:
    with pytest.raises(SiteError, match=r"^<site>: a site file must be a YAML mapping"):
        parse_site("[]")


def test_site_error_is_a_value_error() -> None:
    assert issubclass(SiteError, ValueError)


# --- Site files on disk --------------------------------------------------------------------------


def test_load_site_reads_a_file(tmp_path: Path) -> None:
    path = tmp_path / "shop.yaml"
    path.write_text(SMALL_SITE, encoding="utf-8")
    assert load_site(path) == parse_site(SMALL_SITE)
    assert load_site(str(path)) == parse_site(SMALL_SITE)


def test_load_site_names_a_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nowhere" / "shop.yaml"
    with pytest.raises(
        SiteError, match=rf"^{re.escape(str(path))}: cannot read site file: No such"
    ):
        load_site(path)


def test_load_site_names_a_directory_given_as_the_file(tmp_path: Path) -> None:
    with pytest.raises(SiteError, match=rf"^{re.escape(str(tmp_path))}: cannot read site file"):
        load_site(tmp_path)


def test_load_site_names_the_file_and_line_of_a_bad_field(tmp_path: Path) -> None:
    path = tmp_path / "shop.yaml"
    path.write_text(edited("delta_mm: 800", "delta_mn: 800"), encoding="utf-8")
    line = line_of(SMALL_SITE, "thresholds:")
    with pytest.raises(SiteError, match=rf"^{re.escape(str(path))}:{line}: thresholds\.delta_m"):
        load_site(path)


def test_a_site_validated_directly_still_says_what_is_wrong() -> None:
    # Code that builds a Site without parse_site (the twin, the API) gets pydantic's error,
    # whose text still carries the field path of a cross-field problem.
    data = default_site().model_dump()
    data["cameras"] = [{**data["cameras"][0], "source": None}, data["cameras"][2]]
    data["cameras"][1]["id"] = "c1"
    with pytest.raises(ValidationError, match=re.escape("cameras[1].id: duplicate id 'c1'")):
        Site.model_validate(data)
