"""Floor localization (paper 3.2.1, eq. 2-3; issue 4 item 3) and the telemetry it produces.

The cameras are the twin's demo layout with exact calibrations: P and H_c from the true camera
matrix, zhat_c as ``forgetrace calibrate`` estimates it from a noise-free survey. Points are
projected through the true cameras, so what a model gets wrong is the model's own error.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from datetime import UTC, datetime, timedelta
from typing import Any, Literal

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.domain.calibration import (
    calibrate_camera,
    floor_at_height,
    normalise_homography,
    normalise_projection,
)
from backend.domain.events import CranePosition
from backend.domain.site import Site
from sim.camera import PinholeCamera
from sim.scenario import load_scenario, site_for
from sim.survey import survey_site
from workers.detections import CRANE
from workers.localization import (
    AssociationSettings,
    CraneLocalizer,
    HomographyModel,
    LocalizationError,
    ProjectiveModel,
    View,
    equation2,
    floor_at_height_projective,
    floor_model,
    solve_equation3,
    triangulate,
)
from workers.tracking import Track

T0 = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)
Z_RANGE = (0.0, 18_600.0)

_SPEC = load_scenario("demo")
_BASE_SITE = site_for(_SPEC)
PINHOLES = {c.id: c.pinhole() for c in _SPEC.camera_layout.cameras}


def _exact_site() -> Site:
    """The paper shop with each camera's exact P and H, and zhat calibrated without noise."""
    survey = survey_site(_BASE_SITE, list(PINHOLES.values()), noise_px=0.0, seed=0)
    data = _BASE_SITE.model_dump(mode="python")
    for camera in data["cameras"]:
        pinhole = PINHOLES[camera["id"]]
        projection = normalise_projection(
            pinhole.projection_matrix, [(30000.0, 11400.0, 0.0), (10000.0, 5000.0, 0.0)]
        )
        homography = normalise_homography(np.linalg.inv(projection[:, [0, 1, 3]]))
        zhat = calibrate_camera(camera["id"], survey.cameras[camera["id"]]).vertical_displacement
        camera["homography"] = homography.tolist()
        camera["vertical_displacement"] = zhat.tolist()
        camera["projection"] = projection.tolist()
    return Site.model_validate(data)


SITE = _exact_site()


def pixel(camera_id: str, point: Sequence[float] | np.ndarray) -> tuple[float, float]:
    u, v = PINHOLES[camera_id].project(np.array([point], dtype=float))[0][0]
    return float(u), float(v)


def views_of(point: Sequence[float], cameras: Sequence[str]) -> list[View]:
    return [View(c, pixel(c, point)) for c in cameras]


def seen_by(camera: PinholeCamera, point: Sequence[float]) -> bool:
    pixels, depth = camera.project(np.array([point], dtype=float))
    return bool(depth[0] > 0 and camera.in_frame(pixels)[0])


# --- the geometry -------------------------------------------------------------------------


def test_equation2_is_the_calibration_helpers_floor_at_height() -> None:
    camera = SITE.camera("c1")
    pixels = np.array([[100.0, 300.0], [320.0, 240.0], [600.0, 400.0]])
    for p in pixels:
        for z in (0.0, 1800.0, 5000.0):
            np.testing.assert_allclose(
                equation2(camera.homography, camera.vertical_displacement, p, z)[0],
                floor_at_height(camera.homography, camera.vertical_displacement, p[None], z)[0],
            )


@settings(max_examples=40, deadline=None)
@given(
    x=st.floats(14_000, 52_000),
    y=st.floats(3_000, 16_000),
    z=st.floats(0, 8_000),
)
def test_triangulation_recovers_a_point_at_known_height_exactly(
    x: float, y: float, z: float
) -> None:
    point = (x, y, z)
    cameras = [c for c in ("c1", "c2", "c3") if seen_by(PINHOLES[c], point)]
    roles = {PINHOLES[c].role for c in cameras}
    if roles != {"longitudinal", "transverse"}:
        return
    fix = ProjectiveModel(SITE.cameras).locate(views_of(point, cameras), Z_RANGE)
    assert np.hypot(fix.x_mm - x, fix.y_mm - y) < 1e-3
    assert fix.z_mm == pytest.approx(z, abs=1e-3)
    assert fix.residual_mm < 1e-3
    assert fix.reprojection_px is not None
    assert fix.reprojection_px < 1e-6


def test_triangulation_of_raw_matrices_is_exact_and_reports_pixel_errors() -> None:
    point = np.array([33_000.0, 9_000.0, 2_500.0])
    projections = np.array([PINHOLES[c].projection_matrix for c in ("c1", "c2", "c3")])
    pixels = np.array([pixel(c, point) for c in ("c1", "c2", "c3")])
    found, errors = triangulate(projections, pixels)
    np.testing.assert_allclose(found, point, atol=1e-6)
    np.testing.assert_allclose(errors, 0.0, atol=1e-8)
    with pytest.raises(LocalizationError):
        triangulate(projections[:1], pixels[:1])


def test_projective_floor_at_known_height_inverts_the_camera_exactly() -> None:
    camera = SITE.camera("c3")
    assert camera.projection is not None
    for point in ((30_000.0, 10_000.0, 0.0), (36_000.0, 14_000.0, 4_000.0)):
        xy = floor_at_height_projective(camera.projection, pixel("c3", point), point[2])
        np.testing.assert_allclose(xy, point[:2], atol=1e-6)


def hinged_views(point: Sequence[float], cameras: Sequence[str]) -> list[View]:
    """Each camera's view of ``point`` with the hinge a tong length above it."""
    hinge = (point[0], point[1], point[2] + TONG_LENGTH_MM)
    return [View(c, pixel(c, point), pixel(c, hinge), TONG_LENGTH_MM) for c in cameras]


def test_the_hinge_joins_the_triangulation_and_pulls_back_a_fix_whose_tips_are_off() -> None:
    point = (33_000.0, 9_000.0, 2_000.0)
    model = ProjectiveModel(SITE.cameras)
    exact = model.locate(hinged_views(point, ("c1", "c3")), Z_RANGE)
    assert (exact.x_mm, exact.y_mm, exact.z_mm) == pytest.approx(point, abs=1e-3)
    assert exact.cameras == ("c1", "c3")

    # the transverse view's arm tips 4 px off (thin, half hidden); its hinge seen right
    views = hinged_views(point, ("c1", "c3"))
    u, v = views[1].pixel
    off = [views[0], View("c3", (u + 4.0, v), views[1].hinge, TONG_LENGTH_MM)]
    tips_only = model.locate([View(w.camera_id, w.pixel) for w in off], Z_RANGE)
    with_hinge = model.locate(off, Z_RANGE)
    error = {
        name: float(np.hypot(fix.x_mm - point[0], fix.y_mm - point[1]))
        for name, fix in (("tips only", tips_only), ("with hinge", with_hinge))
    }
    assert error["with hinge"] < 0.6 * error["tips only"], error
    # the residual is still the representative points' disagreement
    assert with_hinge.residual_mm > 0


def test_one_views_floor_point_is_the_mean_of_its_tips_and_its_hinge() -> None:
    point = (33_000.0, 9_000.0, 2_000.0)
    model = ProjectiveModel(SITE.cameras)
    (view,) = hinged_views(point, ("c3",))
    assert model.floor_at_height(view, point[2]) == pytest.approx(point[:2], abs=1e-3)
    u, v = view.pixel
    tips_off = View("c3", (u + 4.0, v))
    hinged = View("c3", (u + 4.0, v), view.hinge, TONG_LENGTH_MM)
    alone = np.hypot(*(np.array(model.floor_at_height(tips_off, point[2])) - point[:2]))
    helped = np.hypot(*(np.array(model.floor_at_height(hinged, point[2])) - point[:2]))
    assert helped == pytest.approx(alone / 2, rel=0.05)


def test_the_papers_model_ignores_the_hinge() -> None:
    point = (33_000.0, 9_000.0, 2_000.0)
    model = HomographyModel(SITE.cameras)
    plain = model.locate(views_of(point, ("c1", "c3")), Z_RANGE)
    assert model.locate(hinged_views(point, ("c1", "c3")), Z_RANGE) == plain
    (view,) = hinged_views(point, ("c3",))
    assert model.floor_at_height(view, 1_800.0) == model.floor_at_height(
        View("c3", view.pixel), 1_800.0
    )


@pytest.mark.parametrize("cameras", [("c1", "c3"), ("c2", "c3"), ("c1", "c2", "c3")])
def test_the_papers_model_is_exact_for_a_point_on_the_floor(cameras: tuple[str, ...]) -> None:
    point = (33_000.0, 9_000.0, 0.0)
    fix = HomographyModel(SITE.cameras).locate(views_of(point, cameras), Z_RANGE)
    assert fix.z_mm == pytest.approx(0.0, abs=1e-6)
    assert np.hypot(fix.x_mm - point[0], fix.y_mm - point[1]) < 1e-3
    assert fix.residual_mm < 1e-3


# The paper's constant zhat is exact only on the floor: at height its error grows with z (the
# image shift per mm of height is larger near the camera). Through c1 + c3, exactly calibrated,
# at the yard's centre line (measured here, and stated so a regression shows):
PAPER_MODEL_ERROR_AT_HEIGHT = [
    # (point, xy error mm, height error mm), each +- 10 %
    ((30_000.0, 11_400.0, 1_800.0), 264.0, 122.0),
    ((30_000.0, 11_400.0, 3_000.0), 474.0, 287.0),
    ((30_000.0, 11_400.0, 5_000.0), 914.0, 740.0),
]


@pytest.mark.parametrize(("point", "xy_error", "z_error"), PAPER_MODEL_ERROR_AT_HEIGHT)
def test_the_papers_model_is_biased_at_height_where_triangulation_is_not(
    point: tuple[float, float, float], xy_error: float, z_error: float
) -> None:
    views = views_of(point, ("c1", "c3"))
    paper = HomographyModel(SITE.cameras).locate(views, Z_RANGE)
    projective = ProjectiveModel(SITE.cameras).locate(views, Z_RANGE)
    paper_xy = float(np.hypot(paper.x_mm - point[0], paper.y_mm - point[1]))
    projective_xy = float(np.hypot(projective.x_mm - point[0], projective.y_mm - point[1]))
    print(
        f"\npoint {point}: eq. 2-3 off by {paper_xy:.0f} mm in xy, {paper.z_mm - point[2]:+.0f} "
        f"mm in z; triangulation {projective_xy:.4f} mm"
    )
    assert paper_xy == pytest.approx(xy_error, rel=0.1)
    assert abs(paper.z_mm - point[2]) == pytest.approx(z_error, rel=0.1)
    assert projective_xy < 1e-3


@settings(max_examples=30, deadline=None)
@given(
    x=st.floats(15_000, 50_000),
    y=st.floats(4_000, 15_000),
    z=st.floats(0, 6_000),
    noise=st.lists(st.floats(-3, 3), min_size=4, max_size=4),
)
def test_equation3_finds_the_height_a_dense_search_finds(
    x: float, y: float, z: float, noise: list[float]
) -> None:
    point = (x, y, z)
    cameras = [c for c in ("c1", "c3") if seen_by(PINHOLES[c], point)]
    if len(cameras) < 2:
        return
    h = np.array([SITE.camera(c).homography_matrix for c in cameras])
    d = np.array([np.asarray(SITE.camera(c).vertical_displacement) for c in cameras])
    p = np.array([pixel(c, point) for c in cameras]) + np.reshape(noise, (2, 2))
    found, xy, q = solve_equation3(h, d, p, Z_RANGE)

    def spread(heights: np.ndarray) -> np.ndarray:
        shifted = np.stack(
            [equation2(hc, dc, pc, heights) for hc, dc, pc in zip(h, d, p, strict=True)]
        )
        return np.asarray(((shifted - shifted.mean(axis=0)) ** 2).sum(axis=(0, 2)))

    dense = np.arange(Z_RANGE[0], Z_RANGE[1] + 1.0, 1.0)  # every millimetre
    assert spread(np.array([found]))[0] <= spread(dense).min() + 1e-6
    np.testing.assert_allclose(xy, q.mean(axis=0))


def test_the_projective_model_needs_every_cameras_matrix() -> None:
    data = SITE.model_dump(mode="python")
    data["cameras"][2]["projection"] = None
    data["localization"] = None
    site = Site.model_validate(data)
    with pytest.raises(LocalizationError, match="c3"):
        floor_model(site, "projective")
    assert isinstance(floor_model(site), HomographyModel), "unset: the best the cameras allow"


def test_a_site_that_asks_for_projective_needs_every_cameras_matrix() -> None:
    data = SITE.model_dump(mode="python")
    data["cameras"][2]["projection"] = None
    data["localization"] = "projective"
    with pytest.raises(ValueError, match=r"cameras\[2\]\.projection: camera 'c3' has no 3x4"):
        Site.model_validate(data)


def test_the_site_file_selects_the_model_and_projective_is_the_default() -> None:
    assert SITE.floor_model_name == "projective"
    assert isinstance(floor_model(SITE), ProjectiveModel)
    unset = SITE.model_copy(update={"localization": None})
    assert isinstance(floor_model(unset), ProjectiveModel), "every camera has P"
    paper = SITE.model_copy(update={"localization": "homography"})
    assert isinstance(floor_model(paper), HomographyModel)
    assert isinstance(floor_model(paper, "projective"), ProjectiveModel)


# --- association and telemetry --------------------------------------------------------------

X_ORDER = {"bay-1": ("crane-2", "crane-1")}
"""The twin parks crane-2 at the low-x end: the site's ``rail_order`` says so too."""
TONG_LENGTH_MM = 1_800.0
"""The twin's tongs: the hinge hangs this far above the arm tips."""
CRANE_2 = (20_000.0, 8_000.0, 1_800.0)
CRANE_1 = (42_000.0, 13_000.0, 2_500.0)


def crane_track(
    track_id: int,
    at: tuple[float, float],
    *,
    class_id: int = CRANE,
    hinge: tuple[float, float] | None = None,
) -> Track:
    """A matched, confirmed track whose arm tips' midpoint is ``at`` (px), with the gripper
    centre at ``hinge`` (None: unseen, confidence 0)."""
    u, v = at
    hu, hv, seen = (u, v - 40.0, 0.0) if hinge is None else (*hinge, 1.0)
    keypoints = np.array([[hu, hv, seen], [u - 4.0, v, 1.0], [u + 4.0, v, 1.0]])
    return Track(
        track_id=track_id,
        class_id=class_id,
        box_xyxy=np.array([u - 10.0, v - 60.0, u + 10.0, v + 5.0]),
        keypoints=keypoints,
        score=1.0,
        hits=5,
        age=5,
        frames_since_update=0,
        confirmed=True,
    )


def sightings(
    cranes: dict[str, tuple[float, float, float]], cameras: Sequence[str], first_id: int = 1
) -> dict[str, list[Track]]:
    """Per camera, one track per crane it sees (ids in the order given), with its hinge where
    the camera sees that too."""
    tracks: dict[str, list[Track]] = {}
    for camera in cameras:
        seen = [p for p in cranes.values() if seen_by(PINHOLES[camera], p)]
        tracks[camera] = [
            crane_track(first_id + k, pixel(camera, p), hinge=hinge_pixel(camera, p))
            for k, p in enumerate(seen)
        ]
    return tracks


def hinge_pixel(camera: str, point: Sequence[float]) -> tuple[float, float] | None:
    hinge = (point[0], point[1], point[2] + TONG_LENGTH_MM)
    return pixel(camera, hinge) if seen_by(PINHOLES[camera], hinge) else None


def localizer(
    model: Literal["homography", "projective"] = "projective", **changes: Any
) -> CraneLocalizer:
    return CraneLocalizer(
        SITE,
        floor_model(SITE, model),
        x_order=X_ORDER,
        settings=AssociationSettings(**changes),
    )


def by_crane(facts: Sequence[object]) -> dict[str, object]:
    return {f.crane: f for f in facts}  # type: ignore[attr-defined]


def test_both_roles_give_a_multi_view_fact_with_cameras_residual_and_region() -> None:
    facts = localizer().step(T0, sightings({"a": CRANE_1, "b": CRANE_2}, ("c1", "c2", "c3")))
    assert [f.crane for f in facts] == ["crane-1", "crane-2"]  # the site's order
    for fact, truth in zip(facts, (CRANE_1, CRANE_2), strict=True):
        assert fact.quality == "multi_view"
        assert {SITE.camera(c).role for c in fact.cameras or ()} == {"longitudinal", "transverse"}
        assert (fact.x, fact.y, fact.z) == pytest.approx(truth, abs=1e-2)
        assert fact.residual_mm is not None
        assert fact.residual_mm < 1e-2
        assert fact.region == "yard"
        assert fact.time == T0


def test_identities_follow_the_rail_order_not_the_track_ids() -> None:
    crane_localizer = localizer()
    first = crane_localizer.step(T0, sightings({"a": CRANE_1, "b": CRANE_2}, ("c1", "c3")))
    # every camera's tracker now swaps its two ids (two boxes crossed in the image)
    later = crane_localizer.step(
        T0 + timedelta(seconds=1),
        sightings({"b": CRANE_2, "a": CRANE_1}, ("c1", "c3")),
    )
    for facts in (first, later):
        positions = by_crane(facts)
        assert positions["crane-1"].x == pytest.approx(CRANE_1[0], abs=1.0)  # type: ignore[attr-defined]
        assert positions["crane-2"].x == pytest.approx(CRANE_2[0], abs=1.0)  # type: ignore[attr-defined]


def test_a_fresh_localizer_names_cranes_seen_by_one_camera_by_the_rail_order() -> None:
    facts = by_crane(localizer().step(T0, sightings({"a": CRANE_1, "b": CRANE_2}, ("c1",))))
    assert set(facts) == {"crane-1", "crane-2"}
    assert facts["crane-2"].x < facts["crane-1"].x  # type: ignore[attr-defined]
    assert all(f.quality == "single_view" for f in facts.values())  # type: ignore[attr-defined]


def test_one_view_keeps_the_last_height_and_says_so() -> None:
    crane_localizer = localizer()
    (fix,) = crane_localizer.step(T0, sightings({"a": CRANE_1}, ("c1", "c3")))
    moved = (CRANE_1[0] + 1_000.0, CRANE_1[1], CRANE_1[2])
    (alone,) = crane_localizer.step(T0 + timedelta(seconds=1), sightings({"a": moved}, ("c1",)))
    assert alone.quality == "single_view"
    assert alone.cameras == ("c1",)
    assert alone.residual_mm is None
    assert alone.z == fix.z  # no height invented: the last multi-view one
    assert (alone.x, alone.y) == pytest.approx(moved[:2], abs=1.0)  # right, as the height held


def test_before_any_fix_one_view_assumes_the_initial_height() -> None:
    crane_localizer = localizer("homography", initial_height_mm=1_800.0)
    (alone,) = crane_localizer.step(T0, sightings({"b": CRANE_2}, ("c1",)))
    assert alone.quality == "single_view"
    assert alone.z == 1_800.0
    expected = HomographyModel(SITE.cameras).floor_at_height(View("c1", pixel("c1", CRANE_2)), 1800)
    assert (alone.x, alone.y) == pytest.approx(expected)


def with_cranes(**changes: float | None) -> Site:
    """SITE with every crane's ``changes`` (travel_height_mm, max_height_mm, tong_length_mm)."""
    cranes = tuple(c.model_copy(update=changes) for c in SITE.cranes)
    return SITE.model_copy(update={"cranes": cranes})


def test_the_localizer_uses_the_hinge_only_where_the_site_gives_the_tong_length() -> None:
    tracks = sightings({"a": CRANE_1}, ("c1", "c3"))
    for (track,) in tracks.values():  # every hinge 6 px off: the fix shows whether it is used
        track.keypoints[0, :2] += (6.0, 0.0)
    without = CraneLocalizer(with_cranes(tong_length_mm=None), x_order=X_ORDER)
    (fact,) = without.step(T0, tracks)
    assert (fact.x, fact.y, fact.z) == pytest.approx(CRANE_1, abs=1e-2)
    with_tongs = CraneLocalizer(with_cranes(tong_length_mm=TONG_LENGTH_MM), x_order=X_ORDER)
    (fact,) = with_tongs.step(T0, tracks)
    assert fact.quality == "multi_view"
    assert float(np.hypot(fact.x - CRANE_1[0], fact.y - CRANE_1[1])) > 10.0


def test_before_any_fix_one_view_assumes_the_cranes_travel_height_from_the_site() -> None:
    crane_localizer = CraneLocalizer(with_cranes(travel_height_mm=1_800.0), x_order=X_ORDER)
    (alone,) = crane_localizer.step(T0, sightings({"b": CRANE_2}, ("c1",)))
    assert alone.quality == "single_view"
    assert alone.z == 1_800.0  # CRANE_2's true height: its floor position is then right
    assert (alone.x, alone.y) == pytest.approx(CRANE_2[:2], abs=1.0)


def test_views_that_only_meet_above_the_cranes_highest_hoist_position_are_held_there() -> None:
    # CRANE_1 stands with its gripper at 2.5 m; a site that says its hoist tops out at 2 m
    # cannot place it higher, whatever the views say.
    low_hoist = CraneLocalizer(with_cranes(max_height_mm=2_000.0), x_order=X_ORDER)
    facts = by_crane(low_hoist.step(T0, sightings({"a": CRANE_1}, ("c1", "c3"))))
    assert facts["crane-1"].z == 2_000.0  # type: ignore[attr-defined]
    assert facts["crane-1"].residual_mm > 100  # type: ignore[attr-defined]
    free = by_crane(localizer().step(T0, sightings({"a": CRANE_1}, ("c1", "c3"))))
    assert free["crane-1"].z == pytest.approx(CRANE_1[2], abs=1.0)  # type: ignore[attr-defined]


def test_before_any_fix_two_longitudinal_views_pair_at_the_travel_height() -> None:
    site = with_cranes(travel_height_mm=1_800.0)
    facts = by_crane(
        CraneLocalizer(site, x_order=X_ORDER).step(T0, sightings({"b": CRANE_2}, ("c1", "c2")))
    )
    # one crane seen by both long cameras, not two cranes each seen once
    assert set(facts) == {"crane-2"}
    assert facts["crane-2"].cameras == ("c1", "c2")  # type: ignore[attr-defined]
    assert (facts["crane-2"].x, facts["crane-2"].y) == pytest.approx(CRANE_2[:2], abs=50.0)  # type: ignore[attr-defined]


def test_a_crane_seen_far_off_by_one_camera_keeps_its_identity_when_a_near_one_takes_over() -> None:
    # crane-1 comes down the yard from the far end of c1's view, seen by c1 alone (where a
    # pixel is metres of yard), then by c2 alone: the same crane, not crane-2's first sighting.
    site = with_cranes(travel_height_mm=1_800.0)
    crane_localizer = CraneLocalizer(site, x_order=X_ORDER)
    far = next(
        (x, 9_000.0, 1_800.0)
        for x in np.arange(64_000.0, 30_000.0, -500.0)
        if seen_by(PINHOLES["c1"], (x, 9_000.0, 1_800.0))
    )
    for k in range(5):
        crane_localizer.step(T0 + timedelta(seconds=k), sightings({"a": far}, ("c1",)))
    near = next(
        (x, 9_000.0, 1_800.0)
        for x in np.arange(far[0] - 2_000.0, 0.0, -500.0)
        if seen_by(PINHOLES["c2"], (x, 9_000.0, 1_800.0))
    )
    later = T0 + timedelta(seconds=5 + (far[0] - near[0]) / 1_500.0)
    facts = by_crane(crane_localizer.step(later, sightings({"a": near}, ("c2",), first_id=9)))
    assert set(facts) == {"crane-1"}
    assert facts["crane-1"].x == pytest.approx(near[0], abs=500.0)  # type: ignore[attr-defined]


def test_a_crane_unseen_for_minutes_is_not_free_to_be_anywhere() -> None:
    # crane-1 was last seen minutes ago, 40 m down the yard (parked under a camera); crane-2 was
    # seen two seconds ago, 2 m from where one camera now sees a crane: that is crane-2.
    def first_sighting_goes_to(crane_localizer: CraneLocalizer) -> str:
        parked = (60_000.0, 8_000.0, 1_800.0)
        crane_localizer.step(T0, sightings({"a": CRANE_2, "b": parked}, ("c1", "c2", "c3")))
        later = T0 + timedelta(seconds=300)
        crane_localizer.step(later, sightings({"a": CRANE_2}, ("c1", "c3"), first_id=5))
        moved = (CRANE_2[0] + 2_000.0, CRANE_2[1], CRANE_2[2])
        facts = crane_localizer.step(
            later + timedelta(seconds=2), sightings({"a": moved}, ("c1",), first_id=7)
        )
        (fact,) = [f for f in facts if f.quality != "predicted"]
        assert fact.x == pytest.approx(moved[0], abs=100.0)
        return fact.crane

    assert first_sighting_goes_to(localizer()) == "crane-2"
    # (without the rail separation, which alone would refuse crane-1 2 m from crane-2)
    unbridged = SITE.model_copy(update={"rail_separation_mm": None})
    uncapped = CraneLocalizer(
        unbridged, x_order=X_ORDER, settings=AssociationSettings(unseen_motion_s=1e9)
    )
    assert first_sighting_goes_to(uncapped) == "crane-1", (
        "uncapped, the long-unseen crane is the cheaper explanation"
    )


def test_neighbours_on_a_rail_are_never_placed_closer_than_their_bridges_allow() -> None:
    # two cranes seen 2 m apart along x: their bridges cannot be, so one sighting is no crane
    behind = (20_000.0, 8_000.0, 1_800.0)
    ahead = (22_000.0, 14_000.0, 1_800.0)
    tracks = sightings({"a": behind, "b": ahead}, ("c1", "c3"))
    unbridged = SITE.model_copy(update={"rail_separation_mm": None})
    free = CraneLocalizer(unbridged, x_order=X_ORDER)
    placed = {f.crane: f.x for f in free.step(T0, tracks)}
    assert placed == pytest.approx({"crane-2": behind[0], "crane-1": ahead[0]}, abs=1.0)

    assert SITE.rail_separation_mm == 6_000.0  # the paper shop's
    apart = CraneLocalizer(SITE, x_order=X_ORDER)  # neighbours at least 3 m apart
    xs = sorted(f.x for f in apart.step(T0, tracks))
    assert len(xs) == 1 or xs[1] - xs[0] >= 3_000.0


def drive_out_of_sight(crane_localizer: CraneLocalizer, to_x: float) -> None:
    """crane-2 stands at x 20 m while crane-1 is seen for five seconds driving up x to
    ``to_x``, 1 m/s, then vanishes (at T0)."""
    standing = (20_000.0, 8_000.0, 1_800.0)
    for second in range(-5, 1):
        driving = (to_x + 1_000.0 * second, 13_000.0, 1_800.0)
        tracks = sightings({"a": standing, "b": driving}, ("c1", "c2", "c3"))
        crane_localizer.step(T0 + timedelta(seconds=second), tracks)


def follow(crane_localizer: CraneLocalizer, seconds: int) -> list[CranePosition]:
    """crane-2 drives on from x 20 m at 1 m/s, seen by c1 and c3: the facts of each second."""
    facts: list[CranePosition] = []
    for second in range(1, seconds + 1):
        followed = (20_000.0 + 1_000.0 * second, 8_000.0, 1_800.0)
        tracks = sightings({"a": followed}, ("c1", "c3"))
        step = crane_localizer.step(T0 + timedelta(seconds=second), tracks)
        facts.extend(f for f in step if f.quality != "predicted")
    return facts


def test_a_crane_that_drove_out_of_sight_makes_way_for_its_neighbour() -> None:
    # crane-1 vanished at x 30 m, driving on out of sight; crane-2 follows, seen all the way,
    # past where crane-1 would block it. Unseen, crane-1 may have driven on: it makes way, and
    # crane-2's sightings stay crane-2's instead of becoming crane-1's for being near where
    # crane-1 was last seen.
    crane_localizer = localizer()
    drive_out_of_sight(crane_localizer, to_x=30_000.0)
    facts = follow(crane_localizer, seconds=9)
    assert [(f.crane, round(f.x, -2)) for f in facts] == [
        ("crane-2", 20_000.0 + 1_000.0 * second) for second in range(1, 10)
    ]
    # crane-1 reappears ahead of crane-2, where it drove to: both keep their names
    back = (40_000.0, 13_000.0, 1_800.0)
    tracks = sightings({"a": (29_000.0, 8_000.0, 1_800.0), "b": back}, ("c1", "c3"))
    placed = {f.crane: f.x for f in crane_localizer.step(T0 + timedelta(seconds=10), tracks)}
    assert placed == pytest.approx({"crane-2": 29_000.0, "crane-1": back[0]}, abs=100.0)


def test_a_crane_standing_when_last_seen_makes_no_way() -> None:
    # crane-1 was seen standing at x 30 m, then not at all: it is still there for the rail
    # order, and crane-2's sightings within the bridges' gap of it are not crane-2's
    crane_localizer = localizer()
    standing, parked = (20_000.0, 8_000.0, 1_800.0), (30_000.0, 13_000.0, 1_800.0)
    for second in range(-5, 1):
        tracks = sightings({"a": standing, "b": parked}, ("c1", "c2", "c3"))
        crane_localizer.step(T0 + timedelta(seconds=second), tracks)
    assert SITE.rail_separation_mm == 6_000.0  # the bridges at least 3 m apart
    assert max(f.x for f in follow(crane_localizer, seconds=9) if f.crane == "crane-2") < 27_000.0


def test_a_crane_lost_while_driving_has_not_stopped_dead_for_its_neighbour() -> None:
    # crane-1 parked at 52 m, last seen two minutes ago; crane-2 seen driving up x at 1.2 m/s
    # to 40 m, then lost. 3 s on, one camera sees a crane at 43.4 m: braking as hard as it
    # can (500 mm/s^2), crane-2 is past 41.4 m by then, so crane-1 there would stand within
    # the bridges' 3 m of it. The sighting is crane-2's.
    def lose_crane_2_driving(crane_localizer: CraneLocalizer) -> None:
        parked = (52_000.0, 13_000.0, 1_800.0)
        start = T0 - timedelta(seconds=120)
        crane_localizer.step(start, sightings({"a": CRANE_2, "b": parked}, ("c1", "c2", "c3")))
        for second in range(-5, 1):
            driving = (40_000.0 + 1_200.0 * second, 8_000.0, 1_800.0)
            tracks = sightings({"a": driving}, ("c1", "c3"), first_id=3)
            crane_localizer.step(T0 + timedelta(seconds=second), tracks)

    ahead, later = (43_400.0, 8_000.0, 1_800.0), T0 + timedelta(seconds=3)
    braking, stopping_dead = localizer(), localizer(braking_mm_s2=None)
    for crane_localizer in (braking, stopping_dead):
        lose_crane_2_driving(crane_localizer)
    # the rail order's test: crane-1 may stand there only if crane-2 could have stopped dead
    assert braking._make_way(later, {"crane-1": ahead[0]}) is None
    assert stopping_dead._make_way(later, {"crane-1": ahead[0]}) is not None
    facts = braking.step(later, sightings({"a": ahead}, ("c2",), first_id=9))
    assert [f.crane for f in facts if f.quality != "predicted"] == ["crane-2"]


def test_a_crane_lost_driving_down_the_rails_has_braked_down_them_too() -> None:
    # crane-1 seen driving down x at 1.2 m/s to 30 m, then lost; crane-2 parked at 10 m. 3 s
    # on, crane-1 is below 28.6 m, so crane-2 cannot stand at 26.6 m, within the bridges' 3 m
    def lose_crane_1_driving_down(crane_localizer: CraneLocalizer) -> None:
        parked = (10_000.0, 8_000.0, 1_800.0)
        for second in range(-5, 1):
            driving = (30_000.0 - 1_200.0 * second, 13_000.0, 1_800.0)
            tracks = sightings({"a": parked, "b": driving}, ("c1", "c2", "c3"))
            crane_localizer.step(T0 + timedelta(seconds=second), tracks)

    later = T0 + timedelta(seconds=3)
    braking, stopping_dead = localizer(), localizer(braking_mm_s2=None)
    for crane_localizer in (braking, stopping_dead):
        lose_crane_1_driving_down(crane_localizer)
    assert braking._make_way(later, {"crane-2": 26_600.0}) is None
    assert stopping_dead._make_way(later, {"crane-2": 26_600.0}) is not None
    # further back, clear of where braking could have stopped it, crane-2 may stand
    assert braking._make_way(later, {"crane-2": 25_000.0}) is not None


def test_an_unseen_crane_makes_no_way_beyond_the_end_of_its_rails() -> None:
    # crane-1 drove out of sight 5 m before the end of the rails; ten minutes later a crane
    # seen 2 m from the end cannot be crane-2, which would need crane-1 beyond the end
    width = SITE.floorplan.width_mm
    crane_localizer = localizer()
    drive_out_of_sight(crane_localizer, to_x=width - 5_000.0)
    crowding = (width - 2_000.0, 8_000.0, 1_800.0)
    later = T0 + timedelta(seconds=600)
    facts = crane_localizer.step(later, sightings({"a": crowding}, ("c1", "c3")))
    assert "crane-2" not in {f.crane for f in facts}


def test_a_one_view_positions_noise_grows_with_its_distance_from_the_camera() -> None:
    # The motion cost divides by this noise: a crane far down c1's view may be metres off along
    # the yard, a near one is held to the fixed floor of the noise (held_height_noise_mm).
    site = with_cranes(travel_height_mm=1_800.0)
    settings = AssociationSettings()

    def noise_at(x: float) -> float:
        crane_localizer = CraneLocalizer(site, x_order=X_ORDER)
        crane_localizer.step(T0, sightings({"a": (x, 9_000.0, 1_800.0)}, ("c1",)))
        (position,) = crane_localizer._state.values()  # one crane seen, whichever it is named
        return position.noise_mm

    xs = [
        x for x in np.arange(2_000.0, 66_000.0, 500.0) if seen_by(PINHOLES["c1"], (x, 9e3, 1.8e3))
    ]
    near, far = noise_at(xs[0]), noise_at(xs[-1])
    assert near == settings.held_height_noise_mm
    assert far > 1.5 * settings.held_height_noise_mm
    assert far < site.floorplan.width_mm  # not the "anywhere along the yard" of no estimate


def test_a_one_view_position_is_surer_across_its_line_of_sight_than_along_it() -> None:
    # c1 looks down the rails from the yard's end: far down its view a crane's unknown height
    # moves its floor point metres along x, its pixel noise only centimetres across.
    crane_localizer = CraneLocalizer(with_cranes(travel_height_mm=1_800.0), x_order=X_ORDER)
    seen = sightings({"a": (50_000.0, 9_000.0, 1_800.0)}, ("c1",))
    crane_localizer.step(T0, seen)
    (first,) = crane_localizer._state.values()
    assert first.sight is None, "a first sighting may be a ghost: not yet pinned"
    crane_localizer.step(T0 + timedelta(seconds=1), seen)
    (position,) = crane_localizer._state.values()
    assert position.sight is not None
    assert abs(position.sight.axis[0]) > 0.99  # along x, c1's line of sight
    assert position.sight.across_mm == AssociationSettings().across_sight_noise_mm
    assert position.noise_mm > 5 * position.sight.across_mm


@pytest.mark.parametrize(
    ("jump", "across_sight_noise_mm", "believed"),
    [
        ((4_000.0, 0.0), 500.0, True),
        ((-4_000.0, 0.0), 500.0, True),
        ((0.0, 4_000.0), 500.0, False),
        ((0.0, -4_000.0), 500.0, False),
        ((0.0, 4_000.0), None, True),
    ],
)
def test_a_jump_across_a_views_line_of_sight_is_a_ghost_where_one_along_it_is_not(
    jump: tuple[float, float], across_sight_noise_mm: float | None, believed: bool
) -> None:
    # One second after c1 alone saw crane-1 far down the yard (twice, so it follows the crane),
    # a new track 4 m further along c1's line of sight may be the crane (its height, and so
    # its x, was a guess); 4 m across it, where c1 places things within its pixel noise, it is
    # a ghost and is left out. With one noise for both directions, both are believed.
    crane_localizer = CraneLocalizer(
        with_cranes(travel_height_mm=1_800.0),
        x_order=X_ORDER,
        settings=AssociationSettings(across_sight_noise_mm=across_sight_noise_mm),
    )
    at = (50_000.0, 9_000.0, 1_800.0)
    for k in range(2):
        crane_localizer.step(T0 + timedelta(seconds=k), sightings({"a": at}, ("c1",)))
    to = (at[0] + jump[0], at[1] + jump[1], at[2])
    assert seen_by(PINHOLES["c1"], to)
    track = replace(crane_track(9, pixel("c1", to)), score=0.7)
    (fact,) = crane_localizer.step(T0 + timedelta(seconds=2), {"c1": [track]})
    assert (fact.quality != "predicted") == believed
    expected = to if believed else at
    assert (fact.x, fact.y) == pytest.approx(expected[:2], abs=300.0)


def test_a_sighting_after_a_long_absence_does_not_pin_the_crane_across_its_line_of_sight() -> None:
    # crane-1 unseen for 40 s, then one c1 sighting where it parks (a ghost, say), then the
    # crane itself 4 m across c1's line of sight from there: it is believed, as the first
    # sighting after the absence was judged no surer across than along
    crane_localizer = CraneLocalizer(with_cranes(travel_height_mm=1_800.0), x_order=X_ORDER)
    at = (50_000.0, 9_000.0, 1_800.0)
    crane_localizer.step(T0, sightings({"a": at}, ("c1",)))
    later = T0 + timedelta(seconds=40)
    crane_localizer.step(later, sightings({"a": at}, ("c1",)))
    to = (at[0], at[1] + 4_000.0, at[2])
    track = replace(crane_track(9, pixel("c1", to)), score=0.7)
    (fact,) = crane_localizer.step(later + timedelta(seconds=1), {"c1": [track]})
    assert fact.quality == "single_view"
    assert (fact.x, fact.y) == pytest.approx(to[:2], abs=300.0)


@pytest.mark.parametrize(("coast_s", "believed"), [(10.0, True), (None, False)])
def test_a_crane_that_drove_out_of_sight_may_have_driven_on_at_its_speed(
    coast_s: float | None, believed: bool
) -> None:
    # crane-2 drives along the rails at 1.2 m/s, seen by c1 and c3, then is unseen for 6 s; a
    # weak c1 track 7.2 m on, where its speed would have taken it, is the crane. Without
    # coasting, the jump from where it was last seen makes it a ghost.
    crane_localizer = localizer(coast_s=coast_s)
    x0, y, z = 30_000.0, 13_000.0, 2_500.0
    for k in range(6):
        crane_localizer.step(
            T0 + timedelta(seconds=k), sightings({"a": (x0 + 1_200.0 * k, y, z)}, ("c1", "c3"))
        )
    on = (x0 + 1_200.0 * 11, y, z)
    track = replace(crane_track(9, pixel("c1", on)), score=0.5)
    facts = crane_localizer.step(T0 + timedelta(seconds=11), {"c1": [track]})
    # (unseen longer than predict_for_s, a crane left out is not reported at all)
    assert [(f.crane, f.quality) for f in facts] == (
        [("crane-2", "single_view")] if believed else []
    )
    if believed:
        assert facts[0].x == pytest.approx(on[0], abs=300.0)


def test_two_longitudinal_views_alone_give_no_height() -> None:
    crane_localizer = localizer()
    (fix,) = crane_localizer.step(T0, sightings({"a": CRANE_1}, ("c1", "c3")))
    (pair,) = crane_localizer.step(
        T0 + timedelta(seconds=1), sightings({"a": CRANE_1}, ("c1", "c2"))
    )
    assert pair.quality == "single_view"
    assert pair.cameras == ("c1", "c2")
    assert pair.z == fix.z
    assert pair.residual_mm is not None  # two views at the held height: how far apart


def test_an_unseen_crane_is_predicted_at_its_last_position_for_a_while() -> None:
    crane_localizer = localizer(predict_for_s=3.0)
    (fix,) = crane_localizer.step(T0, sightings({"a": CRANE_1}, ("c1", "c3")))
    for second in (1, 2, 3):
        (held,) = crane_localizer.step(T0 + timedelta(seconds=second), {"c1": [], "c3": []})
        assert held.quality == "predicted"
        assert held.cameras == ()
        assert held.residual_mm is None
        assert (held.x, held.y, held.z) == (fix.x, fix.y, fix.z)
    assert crane_localizer.step(T0 + timedelta(seconds=4), {}) == []


def test_doors_unmatched_tracks_and_tracks_without_both_tips_are_not_cranes() -> None:
    at = pixel("c3", CRANE_1)
    coasting = crane_track(7, at)
    coasting = Track(**{**coasting.__dict__, "frames_since_update": 1})
    one_tip = crane_track(8, at)
    one_tip.keypoints[2, 2] = 0.0
    tracks = {
        "c1": [crane_track(1, pixel("c1", CRANE_1))],
        "c3": [crane_track(2, at, class_id=1), coasting, one_tip],
    }
    (fact,) = localizer().step(T0, tracks)
    assert fact.quality == "single_view"
    assert fact.cameras == ("c1",)


def test_a_stray_track_that_fits_no_crane_is_left_unassigned() -> None:
    crane_localizer = localizer()
    tracks = sightings({"a": CRANE_1, "b": CRANE_2}, ("c1", "c3"))
    tracks["c3"].append(crane_track(9, (600.0, 30.0)))  # a reflection high on the far wall
    facts = by_crane(crane_localizer.step(T0, tracks))
    assert all(f.quality == "multi_view" for f in facts.values())  # type: ignore[attr-defined]
    assert crane_localizer.last_assignment is not None
    assert [o.track_id for o in crane_localizer.last_assignment.unassigned] == [9]


def test_the_rail_order_must_list_the_rails_cranes() -> None:
    with pytest.raises(LocalizationError, match="bay-1"):
        CraneLocalizer(SITE, x_order={"bay-1": ("crane-1", "crane-3")})


def test_tracks_from_a_camera_the_site_lacks_are_refused() -> None:
    with pytest.raises(LocalizationError, match="c9"):
        localizer().step(T0, {"c9": [crane_track(1, (100.0, 100.0))]})


def test_a_far_and_a_near_view_of_one_role_are_one_crane_placed_by_the_near_one() -> None:
    # crane-1 was last fixed mid-yard a while ago and works at the far end of c1's view, where
    # the pose model's tips are 12 px off (metres of yard there), then comes down the yard into
    # c2's near view. c2's sighting is crane-1, placed where c2 puts it, not crane-2 (seen near
    # c1 at the start) come all that way unseen.
    site = with_cranes(travel_height_mm=1_800.0)
    crane_localizer = CraneLocalizer(site, x_order=X_ORDER)
    crane_2 = (12_000.0, 9_000.0, 1_800.0)
    middle, far = (40_000.0, 9_000.0, 1_800.0), (60_000.0, 9_000.0, 1_800.0)
    near = next(
        (x, 9_000.0, 1_800.0)
        for x in np.arange(far[0] - 2_000.0, 0.0, -500.0)
        if seen_by(PINHOLES["c2"], (x, 9_000.0, 1_800.0))
    )
    assert all(seen_by(PINHOLES["c1"], p) for p in (crane_2, middle, far, near))

    def far_off(track_id: int, point: tuple[float, float, float]) -> Track:
        u, v = pixel("c1", point)
        return crane_track(track_id, (u, v - 12.0))

    crane_localizer.step(
        T0,
        {
            "c1": [crane_track(1, pixel("c1", crane_2)), crane_track(2, pixel("c1", middle))],
            "c3": [crane_track(3, pixel("c3", middle))],
        },
    )
    for k in range(20, 90):
        crane_localizer.step(T0 + timedelta(seconds=k), {"c1": [far_off(2, far)]})
    later = T0 + timedelta(seconds=90 + (far[0] - near[0]) / 1_500.0)
    tracks = {"c1": [far_off(2, near)], "c2": [crane_track(9, pixel("c2", near))]}
    facts = by_crane(crane_localizer.step(later, tracks))
    assert set(facts) == {"crane-1"}
    crane_1 = facts["crane-1"]
    assert crane_1.cameras == ("c1", "c2")  # type: ignore[attr-defined]
    assert crane_1.quality == "single_view"  # type: ignore[attr-defined]
    assert crane_1.x == pytest.approx(near[0], abs=1_000.0)  # type: ignore[attr-defined]


def test_a_weak_track_that_fits_a_crane_only_by_a_long_jump_is_left_out() -> None:
    # crane-1 was fixed by two views, then went out of sight (lowered into a furnace). A weak
    # detection at the far end of the yard 25 s later is a false crane, not crane-1 gone there;
    # a confident one is believed.
    far = (60_000.0, 9_000.0, CRANE_1[2])
    assert seen_by(PINHOLES["c1"], far)
    for score, believed in ((0.5, False), (1.0, True)):
        crane_localizer = localizer()
        crane_localizer.step(T0, sightings({"a": CRANE_1}, ("c1", "c3")))
        track = replace(crane_track(5, pixel("c1", far)), score=score)
        facts = by_crane(crane_localizer.step(T0 + timedelta(seconds=25), {"c1": [track]}))
        assert ("crane-1" in facts) == believed
        assert crane_localizer.last_assignment is not None
        assert len(crane_localizer.last_assignment.unassigned) == (0 if believed else 1)


def test_a_track_judged_no_crane_while_the_crane_was_elsewhere_stays_none_when_it_vanishes() -> (
    None
):
    # A ghost the pose model sees at the far end of c1's view while crane-1 is fixed mid-yard
    # by two views: left out. When crane-1 then goes out of sight, the ghost is still no crane.
    far = (60_000.0, 9_000.0, CRANE_1[2])
    ghost = replace(crane_track(5, pixel("c1", far)), score=0.6)

    def after_ten_seconds_beside_crane_1() -> CraneLocalizer:
        crane_localizer = localizer()
        for k in range(10):
            tracks = sightings({"a": CRANE_1}, ("c1", "c3"))
            tracks["c1"].append(ghost)
            crane_localizer.step(T0 + timedelta(seconds=k), tracks)
            assert crane_localizer.last_assignment is not None
            assert [o.track_id for o in crane_localizer.last_assignment.unassigned] == [5]
        return crane_localizer

    # 30 s later crane-2 comes into c3's view (a new track: the assignment is searched again)
    later = T0 + timedelta(seconds=40)
    crane_2 = crane_track(7, pixel("c3", CRANE_2))
    facts = after_ten_seconds_beside_crane_1().step(later, {"c1": [ghost], "c3": [crane_2]})
    assert [f.crane for f in facts] == ["crane-2"]
    # The same detection as a track never judged is believed: the cost is the judgement's.
    fresh = replace(ghost, track_id=6)
    facts = after_ten_seconds_beside_crane_1().step(later, {"c1": [fresh], "c3": [crane_2]})
    assert [f.crane for f in facts] == ["crane-1", "crane-2"]


def lowered_between_facing_views(crane_localizer: CraneLocalizer) -> CranePosition:
    """crane-2 fixed by c1, c2 and c3 at the travel height at x 40 m, then seen by c1 and c2
    alone (both longitudinal, at the two ends of the yard) with its tongs lowered to 300 mm."""
    at = (40_000.0, 8_000.0)
    crane_localizer.step(T0, sightings({"a": (*at, 1_800.0)}, ("c1", "c2", "c3")))
    lowered = (*at, 300.0)
    assert all(seen_by(PINHOLES[c], lowered) for c in ("c1", "c2"))
    (fact,) = crane_localizer.step(
        T0 + timedelta(seconds=10), sightings({"a": lowered}, ("c1", "c2"))
    )
    return fact


def test_two_facing_views_of_one_role_place_lowered_tongs_where_their_rays_cross() -> None:
    fact = lowered_between_facing_views(localizer())
    assert fact.quality == "single_view"
    assert fact.z == pytest.approx(1_800.0)  # reported: the held height, as for any one role
    assert np.hypot(fact.x - 40_000.0, fact.y - 8_000.0) < 100.0
    # read at the held height, the two views put it metres apart and their mean is still off
    held = lowered_between_facing_views(localizer(crossing_heights=False))
    assert np.hypot(held.x - 40_000.0, held.y - 8_000.0) > 500.0


def test_facing_views_at_the_held_height_keep_the_held_reading() -> None:
    crane_localizer = localizer()
    at = (40_000.0, 8_000.0, 1_800.0)
    crane_localizer.step(T0, sightings({"a": at}, ("c1", "c2", "c3")))
    nudged = {"c1": [crane_track(1, (pixel("c1", at)[0], pixel("c1", at)[1] + 1.0))]}
    nudged["c2"] = sightings({"a": at}, ("c2",))["c2"]
    (fact,) = crane_localizer.step(T0 + timedelta(seconds=1), nudged)
    settings = crane_localizer.settings
    held = CraneLocalizer(SITE, x_order=X_ORDER, settings=replace(settings, crossing_heights=False))
    held.step(T0, sightings({"a": at}, ("c1", "c2", "c3")))
    (same,) = held.step(T0 + timedelta(seconds=1), nudged)
    assert (fact.x, fact.y) == (same.x, same.y)
