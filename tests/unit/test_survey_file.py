"""The survey file: what a plant measures, validated so that every mistake names line and field."""

from __future__ import annotations

import pytest

from backend.domain.survey import (
    CameraSurvey,
    FloorPoint,
    HeightPoint,
    Survey,
    SurveyError,
    parse_survey,
    survey_location,
    survey_to_yaml,
)

GOOD = """\
note: measured by hand on 2024-09-30
cameras:
  c1:
    floor_points:
      - {name: door-1-left, image_px: [174.5, 397.5], floor_mm: [2500, 17000]}
      - {name: door-1-right, image_px: [214.6, 304.0], floor_mm: [9600, 17000]}
    height_points:
      - {name: door-1-left-top, image_px: [170.0, 300.0], floor_image_px: [174.5, 397.5],
         height_mm: 4000}
      - {name: column-top, image_px: [20.0, 10.0], floor_mm: [0, 22800], height_mm: 14000}
"""


def test_a_good_survey_reads_as_written() -> None:
    survey = parse_survey(GOOD, "s.yaml")
    c1 = survey.cameras["c1"]
    assert [p.name for p in c1.floor_points] == ["door-1-left", "door-1-right"]
    assert c1.floor_points[0].floor_mm == (2500.0, 17000.0)
    assert c1.height_points[0].floor_image_px == (174.5, 397.5)
    assert c1.height_points[0].floor_mm is None
    assert c1.height_points[1].floor_mm == (0.0, 22800.0)
    assert c1.height_points[1].height_mm == 14000.0


def test_a_survey_survives_writing_and_reading() -> None:
    survey = parse_survey(GOOD)
    text = survey_to_yaml(survey, header="a header\nof two lines")
    assert text.startswith("# a header\n# of two lines\n")
    assert parse_survey(text) == survey
    # One point per line, so a person can read it.
    assert "      - {name: door-1-left, image_px: [174.5, 397.5], floor_mm: [2500.0, 17000.0]}" in (
        text.splitlines()
    )


def test_a_camera_with_nothing_measured_is_written_and_read_back() -> None:
    survey = Survey(cameras={"c2": CameraSurvey()})
    assert parse_survey(survey_to_yaml(survey)) == survey


@pytest.mark.parametrize(
    ("old", "new", "expected"),
    [
        (
            "height_mm: 4000}",
            "height_mm: 0}",
            "s.yaml:9: cameras.c1.height_points[0].height_mm: a height point needs a height "
            "other than 0",
        ),
        ("floor_image_px: [174.5, 397.5],", "", "s.yaml:8: cameras.c1.height_points[0]: give"),
        ("floor_mm: [9600, 17000]", "floor_mm: [9600]", "s.yaml:6: cameras.c1.floor_points[1]"),
        ("image_px: [174.5, 397.5], floor_mm", "imag_px: [1, 2], floor_mm", "unknown field"),
        ("name: door-1-right", "name: door-1-left", "point name 'door-1-left' is used twice"),
        ("  c1:", "  'bad id':", "s.yaml:3: cameras.bad id"),
        ("note: measured", "notes: measured", "s.yaml:1: notes: unknown field"),
        ("height_mm: 14000", "height_mm: .nan", "height_mm: Input should be a finite number"),
    ],
)
def test_a_bad_survey_names_file_line_and_field(old: str, new: str, expected: str) -> None:
    assert old in GOOD
    with pytest.raises(SurveyError) as caught:
        parse_survey(GOOD.replace(old, new, 1), "s.yaml")
    assert expected in str(caught.value)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("cameras: [1, 2", "s.yaml:1: not valid YAML"),
        ("- c1", "s.yaml: a survey file must be a YAML mapping"),
        ("cameras: {}", "s.yaml:1: cameras: Dictionary should have at least 1 item"),
        ("cameras:\n  c1: {}\n  c1: {}\n", "s.yaml:3: cameras.c1: duplicate key"),
    ],
)
def test_a_survey_that_is_not_one_says_so(text: str, expected: str) -> None:
    with pytest.raises(SurveyError) as caught:
        parse_survey(text, "s.yaml")
    assert str(caught.value).startswith(expected)


def test_a_field_of_a_survey_is_located_by_line() -> None:
    assert survey_location(GOOD, "s.yaml", ("cameras", "c1", "floor_points")) == (
        "s.yaml:4: cameras.c1.floor_points"
    )
    assert survey_location(GOOD, "s.yaml", ("cameras", "c1", "height_points", 1)) == (
        "s.yaml:10: cameras.c1.height_points[1]"
    )


def test_points_can_be_built_in_code() -> None:
    point = HeightPoint(name="t", image_px=(1, 2), floor_mm=(3, 4), height_mm=-500)
    assert point.height_mm == -500  # a pit below the floor is allowed; only 0 is not
    assert FloorPoint(name="f", image_px=(1, 2), floor_mm=(3, 4)).floor_mm == (3.0, 4.0)
