"""``forgetrace calibrate`` end to end: a site and a survey in, the calibrated site out.

The twin surveys its true cameras (``sim.survey``), the survey goes through a YAML file like a
plant's, and the command writes a site that ``load_site`` reads, with only the calibration
changed: comments, order and the camera sources (secrets) kept byte for byte.
"""

from __future__ import annotations

import difflib
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from backend.cli.main import main
from backend.domain.calibration import apply_homography, calibrate_camera, normalise_homography
from backend.domain.survey import Survey, parse_survey, survey_to_yaml
from backend.sites import default_site, load_site
from sim.survey import survey_site
from tests.twin_cameras import FIG5_CAMERAS

PAPER_SHOP = Path(__file__).parents[2] / "backend" / "sites" / "paper-shop.yaml"
SECRET = "rtsp://admin:s3cr%40t@10.1.2.3:554/Streaming/Channels/101?transport=tcp"


@pytest.fixture(scope="module")
def survey() -> Survey:
    return survey_site(default_site(), FIG5_CAMERAS, noise_px=0.7, seed=11)


@pytest.fixture
def site_file(tmp_path: Path) -> Path:
    """The paper shop, with a camera source that holds credentials."""
    text = PAPER_SHOP.read_text(encoding="utf-8")
    text = text.replace(
        "  - id: c2\n    role: longitudinal\n",
        f"  - id: c2\n    role: longitudinal\n    source: {SECRET}  # the NVR's main stream\n",
    )
    path = tmp_path / "site.yaml"
    path.write_text(text, encoding="utf-8")
    return path


def write_survey(directory: Path, survey: Survey, name: str = "survey.yaml") -> Path:
    path = directory / name
    path.write_text(survey_to_yaml(survey, header="twin survey"), encoding="utf-8")
    return path


def calibrate(*args: str | Path) -> int:
    return main(["calibrate", *map(str, args)])


def test_the_calibrated_site_holds_the_survey_s_calibration(
    tmp_path: Path, site_file: Path, survey: Survey, capsys: pytest.CaptureFixture[str]
) -> None:
    survey_file = write_survey(tmp_path, survey)
    out = tmp_path / "calibrated.yaml"

    assert calibrate("--site", site_file, "--survey", survey_file, "--out", out) == 0

    calibrated = load_site(out)
    for camera in FIG5_CAMERAS:
        expected = calibrate_camera(
            camera.camera_id, parse_survey(survey_file.read_text()).cameras[camera.camera_id]
        )
        written = calibrated.camera(camera.camera_id)
        np.testing.assert_allclose(written.homography_matrix, expected.homography, rtol=1e-9)
        np.testing.assert_allclose(
            written.vertical_displacement, expected.vertical_displacement, rtol=1e-9
        )
        assert written.projection is not None
        assert expected.projection is not None
        np.testing.assert_allclose(written.projection, expected.projection, rtol=1e-9)
        # And it is the true camera's: the image centre lands within 50 mm of the truth.
        truth = normalise_homography(np.linalg.inv(camera.projection_matrix[:, [0, 1, 3]]))
        centre = np.array([[320.0, 240.0]])
        miss_mm = np.linalg.norm(
            apply_homography(written.homography_matrix, centre) - apply_homography(truth, centre)
        )
        assert miss_mm < 50.0

    printed = capsys.readouterr().out
    assert "calibrated 3 camera(s)" in printed
    for camera_id in ("c1", "c2", "c3"):
        assert re.search(
            rf"camera {camera_id} \((longitudinal|transverse)\): "
            r"\d+ floor points, \d+ height points",
            printed,
        )
    assert "reprojection RMS" in printed
    assert "vertical displacement zhat = [" in printed
    assert "projection matrix P: estimated from" in printed


def test_only_the_calibration_changes_and_the_secret_source_is_kept_and_never_printed(
    tmp_path: Path, site_file: Path, survey: Survey, capsys: pytest.CaptureFixture[str]
) -> None:
    survey_file = write_survey(tmp_path, survey)
    out = tmp_path / "calibrated.yaml"

    assert calibrate("--site", site_file, "--survey", survey_file, "--out", out, "--report") == 0

    before, after = site_file.read_text(), out.read_text()
    assert f"    source: {SECRET}  # the NVR's main stream\n" in after
    printed = capsys.readouterr()
    assert SECRET not in printed.out + printed.err
    assert "s3cr" not in printed.out + printed.err
    # Every other line is untouched: the diff touches only calibration lines.
    changed = [
        line[1:].strip()
        for line in difflib.unified_diff(before.splitlines(), after.splitlines(), n=0)
        if line[:1] in "+-" and not line.startswith(("+++", "---"))
    ]
    assert changed
    for line in changed:
        assert line.startswith(("- [", "homography:", "vertical_displacement:", "projection:"))
    assert after.startswith("# The paper's hot forging shop")
    original, calibrated = load_site(site_file), load_site(out)
    assert calibrated.model_dump(exclude={"cameras"}) == original.model_dump(exclude={"cameras"})
    for old, new in zip(original.cameras, calibrated.cameras, strict=True):
        fields = {"homography", "vertical_displacement", "projection"}
        assert new.model_dump(exclude=fields) == old.model_dump(exclude=fields)
    source = calibrated.camera("c2").source
    assert source is not None
    assert source.get_secret_value() == SECRET
    # --report names the worst points, to re-check in the field.
    assert "worst floor points" in printed.out


def too_poor_for_p(survey: Survey) -> Survey:
    """c3 surveyed at two door corners and two floor marks (four points, not on one line) and
    one point of known height: enough for its homography, not for its 3x4 P."""
    c3 = survey.cameras["c3"]
    floor = (
        *[p for p in c3.floor_points if p.name.startswith("door")][:2],
        *[p for p in c3.floor_points if p.name.startswith("mark")][:2],
    )
    update = {"floor_points": floor, "height_points": c3.height_points[:1]}
    return Survey(cameras={"c3": c3.model_copy(update=update)})


def test_a_second_calibration_replaces_the_projection_and_a_poorer_survey_removes_it(
    tmp_path: Path, site_file: Path, survey: Survey
) -> None:
    first = tmp_path / "first.yaml"
    assert (
        calibrate("--site", site_file, "--survey", write_survey(tmp_path, survey), "--out", first)
        == 0
    )
    poor = too_poor_for_p(survey)
    second = tmp_path / "second.yaml"
    assert (
        calibrate(
            "--site", first, "--survey", write_survey(tmp_path, poor, "poor.yaml"), "--out", second
        )
        == 0
    )

    site = load_site(second)
    assert site.camera("c3").projection is None
    assert site.camera("c1").projection == load_site(first).camera("c1").projection
    assert second.read_text().count("projection:") == 2


def test_a_survey_too_poor_for_p_is_refused_where_the_site_asks_for_projective(
    tmp_path: Path, site_file: Path, survey: Survey, capsys: pytest.CaptureFixture[str]
) -> None:
    first = tmp_path / "first.yaml"
    assert (
        calibrate("--site", site_file, "--survey", write_survey(tmp_path, survey), "--out", first)
        == 0
    )
    first.write_text(first.read_text() + "localization: projective\n")
    poor = too_poor_for_p(survey)
    second = tmp_path / "second.yaml"
    poor_file = write_survey(tmp_path, poor, "poor.yaml")
    assert calibrate("--site", first, "--survey", poor_file, "--out", second) == 2
    assert "camera 'c3' has no 3x4 projection" in capsys.readouterr().err
    assert not second.exists(), "nothing is written"


def test_a_flow_style_site_is_edited_in_its_own_style(tmp_path: Path, survey: Survey) -> None:
    site = default_site()
    cameras = "\n".join(
        f"  - {{id: {c.id}, role: {c.role}, frame_width_px: 640, frame_height_px: 480, fps: 1, "
        f"homography: [[1, 0, 0], [0, 1, 0], [0, 0, 1]], vertical_displacement: [0, 0.01]}}"
        for c in site.cameras
    )
    text = PAPER_SHOP.read_text()
    start, end = text.index("cameras:\n"), text.index("cranes:\n")
    flow_site = tmp_path / "flow.yaml"
    flow_site.write_text(text[:start] + "cameras:\n" + cameras + "\n" + text[end:])
    out = tmp_path / "out.yaml"

    assert (
        calibrate("--site", flow_site, "--survey", write_survey(tmp_path, survey), "--out", out)
        == 0
    )

    calibrated = load_site(out)
    assert all(c.projection is not None for c in calibrated.cameras)
    assert len(out.read_text().splitlines()) == len(flow_site.read_text().splitlines())


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (
            lambda text: text.replace("  c3:\n", "  c9:\n"),
            r"survey\.yaml:\d+: cameras\.c9: camera 'c9' is not in the site .*site\.yaml "
            r"\(it has c1, c2, c3\)",
        ),
        (
            lambda text: re.sub(
                r"(  c3:\n    floor_points:\n)((?:      - .*\n)+)", _keep_three, text
            ),
            r"survey\.yaml:\d+: cameras\.c3\.floor_points: camera c3: 3 floor points; a "
            r"homography needs at least 4",
        ),
        (
            lambda text: text.replace("height_mm: 4000.0}", "height_mm: 0}", 1),
            r"survey\.yaml:\d+: cameras\.c1\.height_points\[\d+\]\.height_mm: a height point "
            r"needs a height other than 0",
        ),
        (
            lambda text: re.sub(r"image_px: \[[-\d.]+, ", "image_px: [900.0, ", text, count=1),
            r"survey\.yaml:\d+: cameras\.c1\.floor_points\[0\]\.image_px: camera c1: \(900, "
            r"[\d.]+\) is outside the 640x480 frame",
        ),
        (
            lambda text: text.replace("floor_mm:", "floor_xy:", 1),
            r"survey\.yaml:\d+: cameras\.c1\.floor_points\[0\]\.floor_xy: unknown field",
        ),
    ],
    ids=["camera-not-in-site", "three-floor-points", "height-zero", "outside-frame", "typo"],
)
def test_a_bad_survey_is_refused_naming_file_camera_and_field(
    tmp_path: Path,
    site_file: Path,
    survey: Survey,
    capsys: pytest.CaptureFixture[str],
    edit: Callable[[str], str],
    expected: str,
) -> None:
    survey_file = write_survey(tmp_path, survey)
    survey_file.write_text(edit(survey_file.read_text()))
    out = tmp_path / "calibrated.yaml"

    assert calibrate("--site", site_file, "--survey", survey_file, "--out", out) == 2

    err = capsys.readouterr().err
    assert re.search(expected, err), err
    assert not out.exists()


def _keep_three(match: re.Match[str]) -> str:
    return match.group(1) + "".join(match.group(2).splitlines(keepends=True)[:3])


def test_collinear_floor_points_are_refused(
    tmp_path: Path, site_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    survey_file = tmp_path / "line.yaml"
    survey_file.write_text(
        "cameras:\n  c1:\n    floor_points:\n"
        + "".join(
            f"      - {{name: door-{i}, image_px: [{100 + 40 * i}, {300 - 20 * i}], "
            f"floor_mm: [{2500 + 11400 * i}, 17000]}}\n"
            for i in range(5)
        )
        + "    height_points:\n"
        "      - {name: top, image_px: [100, 200], floor_mm: [2500, 17000], height_mm: 4000}\n"
    )
    assert (
        calibrate("--site", site_file, "--survey", survey_file, "--out", tmp_path / "o.yaml") == 2
    )
    err = capsys.readouterr().err
    assert (
        "line.yaml:3: cameras.c1.floor_points: camera c1: "
        "the floor points' floor_mm lie on one line" in err
    )


@pytest.mark.parametrize("missing", ["site", "survey"])
def test_a_missing_file_is_named(
    tmp_path: Path,
    site_file: Path,
    survey: Survey,
    capsys: pytest.CaptureFixture[str],
    missing: str,
) -> None:
    survey_file = write_survey(tmp_path, survey)
    paths = {"site": site_file, "survey": survey_file}
    paths[missing] = tmp_path / "nowhere.yaml"
    code = calibrate(
        "--site", paths["site"], "--survey", paths["survey"], "--out", tmp_path / "o.yaml"
    )
    assert code == 2
    assert f"nowhere.yaml: no such {missing} file" in capsys.readouterr().err


def test_ransac_leaves_out_a_misclicked_point(
    tmp_path: Path, site_file: Path, survey: Survey, capsys: pytest.CaptureFixture[str]
) -> None:
    survey_file = write_survey(tmp_path, survey)
    text = survey_file.read_text()
    first_c3_point = re.search(
        r"  c3:\n    floor_points:\n      - \{name: ([\w.-]+), image_px: \[([-\d.]+),", text
    )
    assert first_c3_point is not None
    name, u = first_c3_point.group(1), float(first_c3_point.group(2))
    spoiled = text.replace(
        f"{{name: {name}, image_px: [{first_c3_point.group(2)},",
        f"{{name: {name}, image_px: [{u + 30 if u < 600 else u - 30},",
        1,
    )
    survey_file.write_text(spoiled)

    out = tmp_path / "o.yaml"
    assert (
        calibrate("--site", site_file, "--survey", survey_file, "--out", out, "--ransac", "3") == 0
    )
    assert f"left out by RANSAC: {name}" in capsys.readouterr().out
