"""Scenario files are validated and say what is wrong (sim.scenario)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from sim.scenario import (
    ScenarioError,
    builtin_scenarios,
    load_scenario,
    parse_scenario,
    site_for,
)


def test_the_built_in_scenarios_load_and_describe_the_papers_setup() -> None:
    assert {"paper", "demo"} <= set(builtin_scenarios())
    paper = load_scenario("paper")
    assert paper.arrivals.per_period == 8
    assert paper.cranes.work_split["crane-1"] == pytest.approx(0.9)
    cameras = {c.id: c for c in paper.camera_layout.cameras}
    assert {c: cameras[c].role for c in cameras} == {
        "c1": "longitudinal",
        "c2": "longitudinal",
        "c3": "transverse",
    }
    assert all((c.width, c.height, c.fps) == (640, 480, 1.0) for c in cameras.values())
    assert cameras["c3"].pinhole().width_px == 640
    demo = load_scenario("demo")
    assert 20 * 60 <= demo.duration_s <= 30 * 60
    assert site_for(demo).crane_ids == ("crane-1", "crane-2")


def _paper_data() -> dict[str, Any]:
    path = Path(__file__).parents[3] / "sim" / "scenarios" / "paper.yaml"
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    assert isinstance(data, dict)
    return data


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d.update(colour="red"), "colour: unknown field"),
        (lambda d: d["sizes"].update(length_mm={"min": 500, "max": 900}), "shortest workpiece"),
        (lambda d: d["routes"][0]["stops"].pop(), "ends with a stop of kind 'exit'"),
        (lambda d: d["arrivals"].update(interarrival_s={"min": 60, "max": 90}), "exactly one"),
        (lambda d: d["pauses"].update(idle_wait_probability=1.5), "less than or equal to 1"),
        (lambda d: d.update(fps=1.5), "whole multiple"),
    ],
)
def test_a_bad_scenario_is_refused_naming_the_field(
    change: Callable[[dict[str, Any]], object], message: str
) -> None:
    data = _paper_data()
    change(data)
    with pytest.raises(ScenarioError, match=message) as error:
        parse_scenario(yaml.safe_dump(data), source="bad.yaml")
    assert "bad.yaml" in str(error.value)


def test_an_unknown_scenario_name_lists_the_known_ones() -> None:
    with pytest.raises(ScenarioError, match=r"known: .*paper"):
        load_scenario("no-such-scenario")


def test_a_typo_in_a_scenario_file_names_its_line_and_field() -> None:
    text = yaml.safe_dump(_paper_data(), sort_keys=False).replace("fps:", "fsp:", 1)
    line = next(n for n, row in enumerate(text.splitlines(), start=1) if row.startswith("fsp:"))
    with pytest.raises(ScenarioError, match=rf"^bad.yaml:{line}: fsp: unknown field"):
        parse_scenario(text, source="bad.yaml")


def test_a_key_given_twice_in_a_scenario_file_is_refused() -> None:
    text = yaml.safe_dump(_paper_data(), sort_keys=False) + "fps: 2\n"
    with pytest.raises(ScenarioError, match=r"fps: duplicate key"):
        parse_scenario(text, source="bad.yaml")
