"""The twin's survey: it measures the shop the way a plant does, through the true cameras."""

from __future__ import annotations

import numpy as np
import pytest

from backend.domain.site import Site
from backend.domain.survey import parse_survey, survey_to_yaml
from backend.sites import default_site
from sim.camera import PinholeCamera
from sim.survey import RAIL_HEIGHT_MM, Landmark, shop_landmarks, survey_camera, survey_site
from tests.twin_cameras import C1, C3, FIG5_CAMERAS


@pytest.fixture(scope="module")
def site() -> Site:
    return default_site()


def test_the_landmarks_are_what_a_surveyor_uses(site: Site) -> None:
    landmarks = {lm.name: lm for lm in shop_landmarks(site)}
    assert len(landmarks) == len(shop_landmarks(site))  # names are unique
    # Rail ends at both ends of both rails, on the floor and at rail height.
    for x in (0, 67000):
        for y in (0, 22800):
            assert landmarks[f"rail-end-x{x}-y{y}"] == Landmark(f"rail-end-x{x}-y{y}", (x, y))
    assert landmarks["column-x0-y0-top"].height_mm == RAIL_HEIGHT_MM
    # Furnace door corners on the floor, and their tops at the door's height.
    door = site.furnace_doors[0]
    assert landmarks[f"{door.id}-left"].floor_mm == door.left
    assert landmarks[f"{door.id}-right-top"] == Landmark(
        f"{door.id}-right-top", door.right, door.height_mm
    )
    # Region corners (not the furnaces': their door corners stand in) and painted marks.
    assert landmarks["forging-corner-0"].floor_mm == site.regions[6].polygon[0]
    assert not any(name.startswith("furnace-") for name in landmarks)
    assert "mark-x2500-y2000" in landmarks


def test_no_floor_mark_is_hidden_inside_a_furnace(site: Site) -> None:
    for landmark in shop_landmarks(site):
        region = site.region_at(*landmark.floor_mm)
        if landmark.height_mm == 0 and region is not None and region.kind == "furnace":
            # Only points on the door face.
            assert landmark.floor_mm[1] == 17000, landmark


def test_the_same_seed_gives_the_same_clicks_and_another_seed_others(site: Site) -> None:
    first = survey_site(site, FIG5_CAMERAS, seed=7)
    assert survey_site(site, FIG5_CAMERAS, seed=7) == first
    other = survey_site(site, FIG5_CAMERAS, seed=8)
    assert other != first
    # The same points are chosen: only the clicks differ.
    for camera_id in first.cameras:
        names = [p.name for p in first.cameras[camera_id].floor_points]
        assert names[:5] == [p.name for p in other.cameras[camera_id].floor_points][:5]


@pytest.mark.parametrize("camera", FIG5_CAMERAS, ids=lambda c: c.camera_id)
def test_every_point_is_seen_by_the_camera_where_it_projects(
    site: Site, camera: PinholeCamera
) -> None:
    survey = survey_site(site, [camera], noise_px=0.0, seed=0).cameras[camera.camera_id]
    assert len(survey.floor_points) >= 15
    assert len(survey.height_points) >= 4
    for point in survey.floor_points:
        pixel, depth = camera.project(np.array([[*point.floor_mm, 0.0]]))
        assert depth[0] > 0
        assert 0 <= point.image_px[0] < camera.width_px
        assert 0 <= point.image_px[1] < camera.height_px
        np.testing.assert_allclose(point.image_px, pixel[0], atol=0.001)
    for height_point in survey.height_points:
        assert height_point.floor_mm is not None
        pixel, _ = camera.project(np.array([[*height_point.floor_mm, height_point.height_mm]]))
        np.testing.assert_allclose(height_point.image_px, pixel[0], atol=0.001)
        if height_point.floor_image_px is not None:
            below, _ = camera.project(np.array([[*height_point.floor_mm, 0.0]]))
            np.testing.assert_allclose(height_point.floor_image_px, below[0], atol=0.001)


def test_a_point_behind_the_camera_or_outside_the_frame_is_not_measured() -> None:
    landmarks = [
        Landmark("behind", (0.0, 11400.0)),  # c1 hangs at x = 500 looking towards +x
        Landmark("far-left", (5000.0, -40000.0)),
        Landmark("ahead", (30000.0, 11400.0)),
        Landmark("top-behind", (0.0, 11400.0), 4000.0),
    ]
    survey = survey_camera(C1, landmarks, np.random.default_rng(0), noise_px=0.0)
    assert [p.name for p in survey.floor_points] == ["ahead"]
    assert survey.height_points == ()


def test_a_height_point_above_a_hidden_floor_point_is_located_from_the_drawing(site: Site) -> None:
    """A column top over a furnace's back wall: seen, but its foot is behind the furnace."""
    column = Landmark("column-x24000-y22800-top", (24000.0, 22800.0), RAIL_HEIGHT_MM)
    survey = survey_camera(C1, [column], np.random.default_rng(0), noise_px=0.0, site=site)
    if not survey.height_points:  # the camera must see it for the test to mean anything
        pytest.fail("c1 does not see the column top")
    (point,) = survey.height_points
    assert point.floor_image_px is None
    assert point.floor_mm == (24000.0, 22800.0)


def test_a_height_point_over_a_floor_point_shares_its_click(site: Site) -> None:
    survey = survey_site(site, [C3], noise_px=0.7, seed=3).cameras["c3"]
    floor = {p.floor_mm: p.image_px for p in survey.floor_points}
    shared = [p for p in survey.height_points if p.floor_mm in floor]
    assert shared
    for point in shared:
        assert point.floor_mm is not None
        assert point.floor_image_px == floor[point.floor_mm]


def test_the_clicks_scatter_with_the_given_noise(site: Site) -> None:
    exact = survey_site(site, FIG5_CAMERAS, noise_px=0.0, seed=0)
    noisy = survey_site(site, FIG5_CAMERAS, noise_px=1.0, seed=0)
    offsets: list[np.ndarray] = []
    for camera_id, camera_survey in noisy.cameras.items():
        truth = {p.name: p.image_px for p in exact.cameras[camera_id].floor_points}
        offsets.extend(
            np.subtract(p.image_px, truth[p.name])
            for p in camera_survey.floor_points
            if p.name in truth
        )
    spread = np.std(np.array(offsets), axis=0)
    assert len(offsets) > 100
    np.testing.assert_allclose(spread, [1.0, 1.0], atol=0.15)


def test_a_twin_survey_is_a_survey_file(site: Site) -> None:
    survey = survey_site(site, FIG5_CAMERAS, seed=1)
    text = survey_to_yaml(survey)
    assert parse_survey(text) == survey
    assert survey.note is not None
    assert "seed 1" in survey.note
