"""Calibration from a survey (equation 2's H_c and zhat_c, and the 3x4 P), against true cameras.

The twin's cameras are the truth: a noise-free survey must give back the true floor homography
and projection matrix, a survey clicked with 0.7 px noise must map its floor points back to
where they were seen (issue 3's check), and a survey that cannot determine a camera must say
which camera and which field.
"""

from __future__ import annotations

import numpy as np
import pytest

from backend.domain.calibration import (
    CalibrationError,
    CameraCalibration,
    apply_homography,
    calibrate_camera,
    estimate_vertical_displacement,
    floor_at_height,
    floor_from_projection,
    normalise_homography,
    project_points,
)
from backend.domain.site import Site
from backend.domain.survey import CameraSurvey, FloorPoint, HeightPoint, Survey
from backend.sites import default_site
from sim.camera import PinholeCamera
from sim.survey import equation2_error_table, format_equation2_table, survey_site
from tests.twin_cameras import C1, C3, FIG5_CAMERAS

NOISE_PX = 0.7
CAMERA_IDS = [camera.camera_id for camera in FIG5_CAMERAS]


def true_homography(camera: PinholeCamera) -> np.ndarray:
    """Image -> floor at z = 0: the inverse of P's columns for x, y and 1."""
    return normalise_homography(np.linalg.inv(camera.projection_matrix[:, [0, 1, 3]]))


def true_projection(camera: PinholeCamera) -> np.ndarray:
    matrix = camera.projection_matrix
    return matrix / np.linalg.norm(matrix[2, :3])


def camera_by_id(camera_id: str) -> PinholeCamera:
    return next(c for c in FIG5_CAMERAS if c.camera_id == camera_id)


def visible_floor_pixels(camera: PinholeCamera, step_mm: float = 2000.0) -> np.ndarray:
    """Pixels where the camera sees the yard floor, on a grid of floor points."""
    xs, ys = np.meshgrid(np.arange(1000, 67000, step_mm), np.arange(1000, 22800, step_mm))
    floor = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)])
    pixels, depth = camera.project(floor)
    return pixels[(depth > 0) & camera.in_frame(pixels)]


@pytest.fixture(scope="module")
def site() -> Site:
    return default_site()


@pytest.fixture(scope="module")
def exact_survey(site: Site) -> Survey:
    return survey_site(site, FIG5_CAMERAS, noise_px=0.0, seed=0)


@pytest.fixture(scope="module")
def noisy_survey(site: Site) -> Survey:
    return survey_site(site, FIG5_CAMERAS, noise_px=NOISE_PX, seed=0)


@pytest.fixture(scope="module")
def exact_calibrations(exact_survey: Survey) -> dict[str, CameraCalibration]:
    return {cid: calibrate_camera(cid, s) for cid, s in exact_survey.cameras.items()}


@pytest.fixture(scope="module")
def noisy_calibrations(noisy_survey: Survey) -> dict[str, CameraCalibration]:
    return {cid: calibrate_camera(cid, s) for cid, s in noisy_survey.cameras.items()}


# --- A noise-free survey recovers the true camera ------------------------------------------


@pytest.mark.parametrize("camera_id", CAMERA_IDS)
def test_a_noise_free_survey_gives_the_true_floor_homography(
    camera_id: str, exact_calibrations: dict[str, CameraCalibration]
) -> None:
    camera = camera_by_id(camera_id)
    estimated = exact_calibrations[camera_id].homography
    truth = true_homography(camera)
    # The survey's pixels are written to 0.001 px, so "exact" means to about 1e-5.
    np.testing.assert_allclose(estimated, truth, rtol=0, atol=2e-5 * np.abs(truth).max())
    pixels = visible_floor_pixels(camera)
    floor_error_mm = np.linalg.norm(
        apply_homography(estimated, pixels) - apply_homography(truth, pixels), axis=1
    )
    assert floor_error_mm.max() < 2.0


@pytest.mark.parametrize("camera_id", CAMERA_IDS)
def test_a_noise_free_survey_gives_the_true_projection_matrix_up_to_scale(
    camera_id: str, exact_calibrations: dict[str, CameraCalibration]
) -> None:
    estimated = exact_calibrations[camera_id].projection
    assert estimated is not None
    truth = true_projection(camera_by_id(camera_id))
    np.testing.assert_allclose(estimated, truth, rtol=0, atol=1e-5 * np.abs(truth).max())
    rms_px = exact_calibrations[camera_id].report.projection_rms_px
    assert rms_px is not None
    assert rms_px < 0.002


@pytest.mark.parametrize("camera_id", CAMERA_IDS)
def test_the_vertical_displacement_brings_surveyed_points_of_known_height_towards_the_floor(
    camera_id: str, exact_survey: Survey, exact_calibrations: dict[str, CameraCalibration]
) -> None:
    """zhat points from an elevated pixel to the pixel below it: down the image (v grows)."""
    calibration = exact_calibrations[camera_id]
    zx, zy = calibration.vertical_displacement
    assert zy > 0
    assert abs(zx) < 0.1 * zy
    points = exact_survey.cameras[camera_id].height_points
    elevated = np.array([p.image_px for p in points])
    heights = np.array([p.height_mm for p in points])
    below = np.array([p.floor_image_px for p in points if p.floor_image_px is not None])
    shifted = elevated + heights[:, None] * calibration.vertical_displacement
    with_below = [p.floor_image_px is not None for p in points]
    before = np.linalg.norm(below - elevated[with_below], axis=1)
    after = np.linalg.norm(below - shifted[with_below], axis=1)
    assert np.sum(after**2) < np.sum(before**2)


# --- Issue 3's check: 0.7 px clicks --------------------------------------------------------


def test_with_0_7_px_clicks_the_homography_maps_floor_points_back_to_where_they_were_seen(
    site: Site,
) -> None:
    """Issue 3: "the calibrated homography maps measured floor points back within 2 px of where
    they were seen".

    The model lands within 2 px of every true floor pixel. Against the clicks themselves, a
    2-D Gaussian of sigma 0.7 px is beyond 2 px with probability exp(-2^2 / (2 0.7^2)) = 1.7 %,
    so over five surveys (about 700 clicks) at least 95 % are within 2 px, none beyond 4 px,
    and each camera's RMS is about sqrt(2) sigma.
    """
    from_seen_all: list[np.ndarray] = []
    for seed in range(5):
        survey = survey_site(site, FIG5_CAMERAS, noise_px=NOISE_PX, seed=seed)
        for camera in FIG5_CAMERAS:
            points = survey.cameras[camera.camera_id].floor_points
            calibration = calibrate_camera(camera.camera_id, survey.cameras[camera.camera_id])
            floor = np.array([p.floor_mm for p in points])
            seen = np.array([p.image_px for p in points])
            mapped_back = apply_homography(np.linalg.inv(calibration.homography), floor)
            truth, _ = camera.project(np.column_stack([floor, np.zeros(len(floor))]))

            assert np.linalg.norm(mapped_back - truth, axis=1).max() < 2.0
            from_seen = np.linalg.norm(mapped_back - seen, axis=1)
            assert from_seen.max() < 4.0
            assert calibration.report.reprojection_rms_px < 1.3 * np.sqrt(2) * NOISE_PX
            assert calibration.report.reprojection_max_px == pytest.approx(from_seen.max())
            from_seen_all.append(from_seen)
    pooled = np.concatenate(from_seen_all)
    assert len(pooled) > 500
    assert np.mean(pooled < 2.0) >= 0.95


def test_with_0_7_px_clicks_the_floor_at_the_image_centre_is_found_within_centimetres(
    noisy_calibrations: dict[str, CameraCalibration],
) -> None:
    centre = np.array([[320.0, 240.0]])
    errors_mm = {}
    for camera in FIG5_CAMERAS:
        estimated = apply_homography(noisy_calibrations[camera.camera_id].homography, centre)
        errors_mm[camera.camera_id] = float(
            np.linalg.norm(estimated - apply_homography(true_homography(camera), centre))
        )
    print("floor error at the image centre, 0.7 px survey, seed 0:", errors_mm)
    assert max(errors_mm.values()) < 50.0


# --- Equation 2: how good is a constant vertical displacement? ----------------------------


def test_equation_2_at_height_zero_is_the_homography(
    exact_calibrations: dict[str, CameraCalibration],
) -> None:
    calibration = exact_calibrations["c1"]
    pixels = visible_floor_pixels(C1)
    np.testing.assert_allclose(
        floor_at_height(calibration.homography, calibration.vertical_displacement, pixels, 0.0),
        apply_homography(calibration.homography, pixels),
    )


def test_the_constant_vertical_displacement_costs_metres_the_projective_model_does_not(
    site: Site,
    exact_calibrations: dict[str, CameraCalibration],
    noisy_calibrations: dict[str, CameraCalibration],
) -> None:
    """The table issue 4 chooses its default from (printed with ``pytest -s``).

    A point at a known height 1000..5000 mm over the work area, seen by one camera: eq. 2 with
    the surveyed zhat misses its (x, y) by about the height itself for the longitudinal cameras
    (the shift per mm of height is several times larger near the camera than 60 m away), a
    quarter of it for the transverse one; P gets it to survey-noise level.
    """
    tables = {}
    for name, calibrations in (("exact", exact_calibrations), ("0.7 px", noisy_calibrations)):
        rows = [
            row
            for camera in FIG5_CAMERAS
            for row in equation2_error_table(camera, calibrations[camera.camera_id], site)
        ]
        print(f"\nsingle-view floor error at known height, {name} survey:")
        print(format_equation2_table(rows))
        tables[name] = rows

    for row in tables["exact"]:
        assert row.projective_max_mm is not None
        assert row.projective_max_mm < 5.0
        assert row.count > 150
        # eq. 2's error grows with height: about 0.25 to 1.4 mm per mm, never under 0.1.
        assert 0.1 * row.height_mm < row.mean_mm < 1.5 * row.height_mm
    for row in tables["0.7 px"]:
        assert row.projective_mean_mm is not None
        assert row.projective_mean_mm < 100.0
        assert row.projective_mean_mm < row.mean_mm / 5


def test_the_projective_model_inverts_the_true_camera_at_a_known_height() -> None:
    points = np.array([[20000.0, 5000.0, 0.0], [30000.0, 11400.0, 3000.0], [8000.0, 16000.0, 6000]])
    pixels, _ = C1.project(points)
    np.testing.assert_allclose(
        floor_from_projection(C1.projection_matrix, pixels, points[:, 2]),
        points[:, :2],
        atol=1e-6,
    )
    np.testing.assert_allclose(project_points(C1.projection_matrix, points), pixels, atol=1e-9)


@pytest.mark.parametrize(
    ("heights", "shifts", "expected"),
    [
        # One point: the shift over the height.
        ([1000.0], [[0.0, 12.0]], [0.0, 0.012]),
        # Consistent points: the common ratio.
        ([1000.0, 4000.0], [[1.0, 10.0], [4.0, 40.0]], [0.001, 0.01]),
        # Inconsistent: sum h d / sum h^2 (the least-squares answer, weighted by h^2).
        ([1000.0, 2000.0], [[0.0, 10.0], [0.0, 30.0]], [0.0, 70_000.0 / 5_000_000.0]),
        # A point below the floor (a pit) counts with its sign.
        ([-1000.0], [[0.0, -12.0]], [0.0, 0.012]),
    ],
)
def test_the_vertical_displacement_is_the_least_squares_shift_per_mm(
    heights: list[float], shifts: list[list[float]], expected: list[float]
) -> None:
    elevated = np.full((len(heights), 2), 100.0)
    below = elevated + np.array(shifts)
    np.testing.assert_allclose(
        estimate_vertical_displacement(elevated, below, heights), expected, rtol=1e-12
    )


def test_a_height_point_given_only_by_its_floor_position_is_projected_through_the_homography(
    exact_survey: Survey, exact_calibrations: dict[str, CameraCalibration]
) -> None:
    """Without ``floor_image_px``, the pixel below is H^-1 floor_mm; noise-free, the same zhat."""
    survey = exact_survey.cameras["c3"]
    floor_only = survey.model_copy(
        update={
            "height_points": tuple(
                p.model_copy(update={"floor_image_px": None}) for p in survey.height_points
            )
        }
    )
    np.testing.assert_allclose(
        calibrate_camera("c3", floor_only).vertical_displacement,
        exact_calibrations["c3"].vertical_displacement,
        rtol=1e-4,
    )


# --- RANSAC, for a survey with a blunder ---------------------------------------------------


def test_ransac_leaves_out_a_misclicked_floor_point(noisy_survey: Survey) -> None:
    survey = noisy_survey.cameras["c3"]
    blunder = survey.floor_points[3]
    u, v = blunder.image_px
    spoiled = survey.model_copy(
        update={
            "floor_points": (
                *survey.floor_points[:3],
                blunder.model_copy(update={"image_px": (u + 40.0, v - 25.0)}),
                *survey.floor_points[4:],
            )
        }
    )
    plain = calibrate_camera("c3", spoiled)
    robust = calibrate_camera("c3", spoiled, ransac_threshold_px=3.0)

    assert robust.report.outliers == (blunder.name,)
    assert plain.report.outliers == ()
    assert plain.report.worst_floor_point.name == blunder.name
    assert robust.report.reprojection_max_px < 2.0 < plain.report.reprojection_max_px - 10
    centre = np.array([[320.0, 240.0]])
    robust_error = np.linalg.norm(
        apply_homography(robust.homography, centre) - apply_homography(true_homography(C3), centre)
    )
    assert robust_error < 50.0


# --- Surveys that cannot calibrate: each error names the camera and the field ---------------


def floor(name: str, u: float, v: float, x: float, y: float) -> FloorPoint:
    return FloorPoint(name=name, image_px=(u, v), floor_mm=(x, y))


SQUARE = (
    floor("a", 100, 100, 0, 0),
    floor("b", 500, 100, 10000, 0),
    floor("c", 500, 400, 10000, 8000),
    floor("d", 100, 400, 0, 8000),
)
DOOR_TOP = HeightPoint(name="top", image_px=(300, 50), floor_mm=(5000, 0), height_mm=4000)


@pytest.mark.parametrize(
    ("survey", "field", "problem"),
    [
        (CameraSurvey(floor_points=(), height_points=(DOOR_TOP,)), "floor_points", "0 floor"),
        (
            CameraSurvey(floor_points=SQUARE[:3], height_points=(DOOR_TOP,)),
            "floor_points",
            "3 floor points; a homography needs at least 4",
        ),
        (
            CameraSurvey(
                floor_points=tuple(
                    floor(f"rail-{i}", 100 + 50 * i, 300, 5000 * i, 0) for i in range(6)
                ),
                height_points=(DOOR_TOP,),
            ),
            "floor_points",
            "lie on one line",
        ),
        (
            # Three of the four on one line: the homography is not determined.
            CameraSurvey(
                floor_points=(*SQUARE[:2], floor("mid", 300, 100, 5000, 0), SQUARE[2]),
                height_points=(DOOR_TOP,),
            ),
            "floor_points",
            "do not determine",
        ),
        (CameraSurvey(floor_points=SQUARE), "height_points", "no height points"),
    ],
    ids=[
        "no-floor-points",
        "three-floor-points",
        "collinear",
        "three-of-four-collinear",
        "no-heights",
    ],
)
def test_a_survey_that_cannot_calibrate_names_camera_and_field(
    survey: CameraSurvey, field: str, problem: str
) -> None:
    with pytest.raises(CalibrationError) as caught:
        calibrate_camera("c7", survey)
    assert caught.value.loc == ("cameras", "c7", field)
    assert problem in caught.value.problem
    assert str(caught.value).startswith(f"cameras.c7.{field}: ")


def test_with_fewer_than_six_points_there_is_no_projection_matrix_and_the_report_says_why() -> None:
    """Four floor points and one of known height determine H and zhat, but not P's 11 unknowns.

    (Coplanar points cannot reach this far: floor points span the floor, else they are refused,
    and any point of non-zero height lies off it.)
    """
    few = calibrate_camera("c7", CameraSurvey(floor_points=SQUARE, height_points=(DOOR_TOP,)))
    assert few.projection is None
    assert few.report.projection_note == (
        "not estimated: 5 points, the projective model needs 6 or more"
    )
