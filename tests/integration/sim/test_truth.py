"""The twin's ground truth closes the loop with the product (issue 3, "Perfect perception").

Folding ``truth/facts.jsonl`` (what perfect perception would record) with the product's own
projection reproduces every ground-truth event of ``truth/events.jsonl`` at a tolerance of 0 s
(EDA 100 %, the paper's eq. 12) and every placed workpiece within 1 mm; ``forgetrace replay``
and ``forgetrace evaluate`` agree on the written files. The files are what DESIGN.md says.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from backend.cli.main import main
from backend.domain.events import DerivedEvent, Fact, parse_derived, parse_fact
from backend.domain.metrics import evaluate
from backend.domain.projection import fold
from backend.domain.site import Site
from backend.domain.timestamps import parse_time
from backend.sites import default_site
from sim.operations import Simulation, simulate
from sim.scenario import load_scenario
from sim.truth import stationary_runs, write_truth

FILES = ("events.jsonl", "facts.jsonl", "cranes.jsonl", "workpieces.jsonl", "intervals.jsonl")


@pytest.fixture(scope="module")
def site() -> Site:
    return default_site()


@pytest.fixture(scope="module")
def run(site: Site) -> Simulation:
    return simulate(load_scenario("paper"), site, seed=5, duration_s=4 * 3600)


@pytest.fixture(scope="module")
def written(run: Simulation, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_truth(run.truth, tmp_path_factory.mktemp("run"))


def read(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines()]


def events_from(path: Path) -> list[DerivedEvent]:
    return [parse_derived(obj) for obj in read(path)]


def facts_from(path: Path) -> list[Fact]:
    return [parse_fact(obj) for obj in read(path)]


def test_the_truth_folder_holds_every_file_in_the_interchange_formats(written: Path) -> None:
    assert written.name == "truth"
    assert sorted(p.name for p in written.iterdir()) == sorted(FILES)
    events, facts = events_from(written / "events.jsonl"), facts_from(written / "facts.jsonl")
    assert {e.type for e in events} == {"Incoming", "Grasp", "Release", "Outgoing"}
    assert {f.type for f in facts} == {"WorkpieceRegistered", "ActivityObserved"}
    times = [f.time for f in facts]
    assert times == sorted(times)
    crane_rows = read(written / "cranes.jsonl")
    assert {"time", "crane", "x", "y", "z", "tong_opening", "holding"} <= set(crane_rows[0])


def test_perfect_perception_reproduces_every_true_event_at_zero_tolerance(
    written: Path, site: Site
) -> None:
    truth = events_from(written / "events.jsonl")
    result = fold(facts_from(written / "facts.jsonl"), site)
    assert not result.rejections
    assert not [e for e in result.derived if e.type == "Fail"]
    report = evaluate(truth, result.derived, [0])
    assert report.crane[0].eda == 1.0
    assert report.workpiece[0].eda == 1.0
    assert report.crane[0].truth_count > 50
    assert report.localization.mean_mm == pytest.approx(0.0, abs=1e-6)
    scored = [e for e in result.derived if e.type != "None"]
    assert len(scored) == len(truth)


def test_every_placed_workpiece_is_where_the_truth_has_it_within_a_millimetre(
    written: Path, site: Site
) -> None:
    facts = facts_from(written / "facts.jsonl")
    placed = [row for row in read(written / "workpieces.jsonl") if row["state"] == "placed"]
    assert placed
    for row in placed:
        state = fold(facts, site, until=parse_time(str(row["time"]))).state
        piece = state.workpieces[str(row["workpiece"])]
        assert piece.status == "Placed"
        error = math.dist((piece.x, piece.y, piece.z), (row["x"], row["y"], row["z"]))
        assert error <= 1.0, row


def test_the_intervals_are_what_the_proposal_rule_finds_in_the_crane_track(
    written: Path, run: Simulation, site: Site
) -> None:
    rows = read(written / "cranes.jsonl")
    intervals = read(written / "intervals.jsonl")
    theta = site.thresholds.theta_mm
    for crane in site.crane_ids:
        track = [row for row in rows if row["crane"] == crane]
        points = [(float(r["x"]), float(r["y"]), float(r["z"])) for r in track]
        expected = [(track[a]["time"], track[b]["time"]) for a, b in stationary_runs(points, theta)]
        found = [(i["start"], i["end"]) for i in intervals if i["crane"] == crane]
        assert found == expected
    handled = {(h.crane, h.time) for h in run.truth.handlings}
    for interval in run.truth.intervals:
        if interval.label == "none":
            continue
        assert interval.handling_time is not None
        assert interval.start < interval.handling_time < interval.end  # t_act inside (eq. 5)
        assert (interval.crane, interval.handling_time) in handled
    labelled = sum(1 for i in run.truth.intervals if i.label != "none")
    assert labelled == len(run.truth.handlings)


def test_replay_and_evaluate_on_the_written_files_score_100_percent(
    written: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    derived = tmp_path / "derived.jsonl"
    assert main(["replay", str(written / "facts.jsonl"), "--derived", str(derived)]) == 0
    state = json.loads(capsys.readouterr().out)
    assert all(
        piece["state"] in ("Placed", "Carried", "Terminated")
        for piece in state["workpieces"].values()
    )
    truth = str(written / "events.jsonl")
    arguments = ["evaluate", "--truth", truth, "--detected", str(derived), "--tolerances", "0,5"]
    assert main([*arguments, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert [p["eda"] for p in report["eda"]["crane"]] == [1.0, 1.0]
    assert [p["eda"] for p in report["eda"]["workpiece"]] == [1.0, 1.0]
    assert report["localization"]["share_under_800mm"] == 1.0
