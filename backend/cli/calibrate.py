"""``forgetrace calibrate``: turn a camera survey into the calibration of a site file.

The command-line edge of ``backend.domain.calibration`` (the paper's equation 2: the homography
H_c and the vertical displacement vector zhat_c of each camera, plus the full 3x4 projection
matrix where the survey allows it). It reads a site and a survey (``backend.domain.survey``),
calibrates every camera in the survey, writes the site again with only those cameras'
calibration changed (comments, order and camera sources kept byte for byte), and prints how
well each calibration fits its own survey.

    forgetrace calibrate --site SITE.yaml --survey SURVEY.yaml --out NEW_SITE.yaml [--report]

Exit codes: 0 on success; 2 for an input that cannot be used (a missing file, a bad site or
survey, too few or degenerate points, a camera the site does not have), with every problem on
stderr naming the file, line, camera and field. Nothing is written unless every camera
calibrates.
"""

from __future__ import annotations

import argparse
import os
import stat
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from backend.cli.common import UsageError, fail
from backend.domain.calibration import CalibrationError, CameraCalibration, calibrate_camera
from backend.domain.site import Site, SiteError, parse_site
from backend.domain.survey import (
    CameraSurvey,
    Survey,
    SurveyError,
    parse_survey,
    survey_location,
)
from backend.sites.rewrite import CameraCalibrationValues, SiteRewriteError, rewrite_calibration

EXIT_OK = 0
EXIT_BAD_INPUT = 2
WORST_POINTS_SHOWN = 5


def register(subparsers: Any) -> None:
    """Add the ``calibrate`` parser to ``forgetrace``'s sub-commands."""
    parser = subparsers.add_parser(
        "calibrate",
        help="calibrate cameras from surveyed floor points and points of known height",
        description=(
            "Estimate each surveyed camera's homography (image to floor), vertical displacement "
            "vector (the paper's eq. 2) and, with six or more non-coplanar points, its 3x4 "
            "projection matrix; write the site with that calibration filled in."
        ),
    )
    parser.add_argument("--site", required=True, type=Path, metavar="SITE.yaml", help="the site")
    parser.add_argument(
        "--survey", required=True, type=Path, metavar="SURVEY.yaml", help="the measured points"
    )
    parser.add_argument(
        "--out", required=True, type=Path, metavar="NEW_SITE.yaml", help="the calibrated site"
    )
    parser.add_argument(
        "--report",
        action="store_true",
        help="also list each camera's worst-fitting points by name, to re-check in the field",
    )
    parser.add_argument(
        "--ransac",
        type=_positive_float,
        metavar="PX",
        help="leave out floor points that disagree with the rest by more than PX pixels",
    )
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    try:
        site_text = _read(args.site, "site")
        survey_text = _read(args.survey, "survey")
        try:
            site = parse_site(site_text, source=str(args.site))
        except SiteError as exc:
            raise UsageError(str(exc)) from exc
        try:
            survey = parse_survey(survey_text, source=str(args.survey))
        except SurveyError as exc:
            raise UsageError(str(exc)) from exc
        calibrations = calibrate_survey(
            site, survey, survey_text, str(args.site), str(args.survey), args.ransac
        )
        try:
            new_text = rewrite_calibration(
                site_text,
                {
                    cal.camera_id: CameraCalibrationValues(
                        cal.homography, cal.vertical_displacement, cal.projection
                    )
                    for cal in calibrations
                },
                source=str(args.site),
            )
        except (SiteRewriteError, SiteError) as exc:
            raise UsageError(str(exc)) from exc
        _write_atomically(args.out, new_text, mode_like=args.site)
    except UsageError as exc:
        return fail(str(exc))
    print(f"calibrated {len(calibrations)} camera(s) of {site.name!r}; wrote {args.out}")
    for calibration in calibrations:
        print()
        print(format_report(calibration, site, detailed=args.report))
    untouched = [c.id for c in site.cameras if c.id not in survey.cameras]
    if untouched:
        print(f"\nnot in the survey, calibration unchanged: {', '.join(untouched)}")
    return EXIT_OK


def calibrate_survey(
    site: Site,
    survey: Survey,
    survey_text: str,
    site_source: str,
    survey_source: str,
    ransac_threshold_px: float | None = None,
) -> list[CameraCalibration]:
    """Calibrate every surveyed camera; ``UsageError`` lists every problem found, located."""
    problems: list[str] = []
    calibrations: list[CameraCalibration] = []
    site_ids = [c.id for c in site.cameras]
    for camera_id, camera_survey in survey.cameras.items():
        if camera_id not in site_ids:
            where = survey_location(survey_text, survey_source, ("cameras", camera_id))
            problems.append(
                f"{where}: camera {camera_id!r} is not in the site {site_source} "
                f"(it has {', '.join(site_ids)})"
            )
            continue
        camera = site.camera(camera_id)
        problems.extend(
            f"{survey_location(survey_text, survey_source, loc)}: {problem}"
            for loc, problem in _outside_frame(
                camera_id, camera_survey, camera.frame_width_px, camera.frame_height_px
            )
        )
        try:
            calibrations.append(
                calibrate_camera(camera_id, camera_survey, ransac_threshold_px=ransac_threshold_px)
            )
        except CalibrationError as exc:
            where = survey_location(survey_text, survey_source, exc.loc)
            problems.append(f"{where}: camera {camera_id}: {exc.problem}")
    if problems:
        raise UsageError("\n".join(problems))
    return calibrations


def format_report(calibration: CameraCalibration, site: Site, *, detailed: bool = False) -> str:
    """How well one camera's calibration fits its survey, for a process engineer."""
    report = calibration.report
    camera = site.camera(calibration.camera_id)
    zx, zy = calibration.vertical_displacement
    lines = [
        f"camera {calibration.camera_id} ({camera.role}): {report.floor_point_count} floor "
        f"points, {report.height_point_count} height points",
        f"  floor points, floor_mm -> image: reprojection RMS {report.reprojection_rms_px:.2f} px,"
        f" max {report.reprojection_max_px:.2f} px (worst: {report.worst_floor_point.name})",
        f"  floor points, image -> floor: RMS {report.floor_rms_mm:.0f} mm, "
        f"max {report.floor_max_mm:.0f} mm",
        f"  vertical displacement zhat = [{zx:.6g}, {zy:.6g}] px/mm, fit residual RMS "
        f"{report.displacement_rms_px:.2f} px; eq. 2 at the height points: RMS "
        f"{report.equation2_rms_mm:.0f} mm, max {report.equation2_max_mm:.0f} mm",
    ]
    if calibration.projection is not None:
        lines.append(
            f"  projection matrix P: {report.projection_note}, reprojection RMS "
            f"{report.projection_rms_px:.2f} px, max {report.projection_max_px:.2f} px; "
            f"at the height points: RMS {report.projective_rms_mm:.0f} mm"
        )
    else:
        lines.append(f"  projection matrix P: {report.projection_note}")
    if report.outliers:
        lines.append(f"  left out by RANSAC: {', '.join(report.outliers)}")
    if detailed:
        worst = sorted(report.floor_residuals, key=lambda r: r.image_px, reverse=True)
        lines.append("  worst floor points (px in the image, mm on the floor):")
        lines.extend(
            f"    {r.name}: {r.image_px:.2f} px, {r.floor_mm:.0f} mm"
            for r in worst[:WORST_POINTS_SHOWN]
        )
        worst_heights = sorted(report.equation2_residuals, key=lambda r: r.floor_mm, reverse=True)
        lines.append("  worst height points (zhat fit px, eq. 2 mm):")
        lines.extend(
            f"    {r.name}: {r.image_px:.2f} px, {r.floor_mm:.0f} mm"
            for r in worst_heights[:WORST_POINTS_SHOWN]
        )
    return "\n".join(lines)


def _outside_frame(
    camera_id: str, survey: CameraSurvey, width_px: int, height_px: int
) -> list[tuple[tuple[int | str, ...], str]]:
    """Survey pixels outside the camera's frame: a typo, or a point from another camera."""
    found: list[tuple[tuple[int | str, ...], str]] = []
    for field in ("floor_points", "height_points"):
        for index, point in enumerate(getattr(survey, field)):
            for name in ("image_px", "floor_image_px"):
                pixel = getattr(point, name, None)
                if pixel is None:
                    continue
                u, v = pixel
                if not (0 <= u <= width_px and 0 <= v <= height_px):
                    found.append(
                        (
                            ("cameras", camera_id, field, index, name),
                            f"camera {camera_id}: ({u:g}, {v:g}) is outside the "
                            f"{width_px}x{height_px} frame",
                        )
                    )
    return found


def _read(path: Path, what: str) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise UsageError(f"{path}: no such {what} file") from exc
    except UnicodeDecodeError as exc:
        raise UsageError(f"{path}: not UTF-8 text ({exc.reason})") from exc
    except OSError as exc:
        raise UsageError(f"{path}: cannot read {what} file: {exc.strerror or exc}") from exc


def _write_atomically(path: Path, text: str, mode_like: Path) -> None:
    """Write ``text`` to ``path`` so that a reader never sees half a site file.

    The new file gets the permissions of ``mode_like`` (the input site: it may hold secrets).
    """
    directory = path.parent if str(path.parent) else Path(".")
    try:
        handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", dir=directory)
    except OSError as exc:
        raise UsageError(f"{path}: cannot write: {exc.strerror or exc}") from exc
    try:
        with os.fdopen(handle, "w", encoding="utf-8") as out:
            out.write(text)
        os.chmod(temporary, stat.S_IMODE(mode_like.stat().st_mode))
        os.replace(temporary, path)
    except OSError as exc:
        Path(temporary).unlink(missing_ok=True)
        raise UsageError(f"{path}: cannot write: {exc.strerror or exc}") from exc


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not np.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number of pixels: {text!r}")
    return value
