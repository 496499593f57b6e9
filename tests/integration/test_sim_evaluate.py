"""``forgetrace sim evaluate DIR``: the real pipeline over a short twin run, scored (issue 5).

A 90 s ``demo`` run (seed 3: both cranes stand still for a while, one moves on) is generated
with its calibrated site; the shipped pose model runs on it. The activity classifier is a tiny
untrained network exported the way training exports one, with its output biased to ``grasp``:
accuracy is not the question here (the model card's is), only that proposals become clips,
clips become well-formed facts with deterministic ids, the MES facts come from the truth file
and perception's never do, the report has the contract's shape plus throughput and latency, and
bad input is refused naming the file.
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest

from backend.cli.main import main
from backend.cli.sim_evaluate import latency_rows
from backend.domain.events import (
    ActivityObserved,
    CraneRecovered,
    DerivedEvent,
    keyed_event_id,
    parse_fact,
)
from backend.sites import load_site
from tests.sim_run import SHORT_RUN_S
from workers.clip_symmetries import DEFAULT_SYMMETRIES
from workers.pipeline import Decision

POSE_MODEL = Path(__file__).resolve().parents[2] / "models" / "pose.onnx"
CARRY_MODEL = POSE_MODEL.with_name("carry.onnx")
DURATION_S = SHORT_RUN_S


@pytest.fixture(scope="module")
def run_dir(short_demo_run: Path) -> Path:
    return short_demo_run


def evaluate_json(argv: list[str], capsys: pytest.CaptureFixture[str]) -> dict[str, Any]:
    assert main(argv) == 0, capsys.readouterr().err
    report: dict[str, Any] = json.loads(capsys.readouterr().out)
    return report


@pytest.fixture(scope="module")
def closing(
    run_dir: Path, grasping_model: Path, tmp_path_factory: pytest.TempPathFactory
) -> tuple[dict[str, Any], Path]:
    # the facts go into the trace's folder, which neither option's folder exists yet
    out = tmp_path_factory.mktemp("out") / "trace" / "facts.jsonl"
    argv = ["sim", "evaluate", str(run_dir), "--model", str(POSE_MODEL)]
    argv += ["--activity-model", str(grasping_model), "--json", "--quiet", "--out", str(out)]
    argv += ["--trace", str(out.parent)]
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(argv) == 0
    report: dict[str, Any] = json.loads(printed.getvalue())
    return report, out


def test_the_report_has_the_evaluate_contract_and_throughput(
    closing: tuple[dict[str, Any], Path],
) -> None:
    report, _ = closing
    assert {"eda", "localization", "latency", "throughput", "latency_breakdown"} <= set(report)
    for kind in ("crane", "workpiece"):
        curve = report["eda"][kind]
        assert [p["tolerance_s"] for p in curve] == list(range(61))
        assert all(0.0 <= p["eda"] <= 1.0 for p in curve)
    assert set(report["localization"]) == {"count", "mean_mm", "std_mm", "share_under_800mm"}
    throughput = report["throughput"]
    assert throughput["realtime_factor"] > 0
    assert throughput["shop_s"] == DURATION_S
    assert throughput["stage_s"]["steps"] == DURATION_S
    assert throughput["stage_s"]["pose"] > 0


def test_the_pipeline_produced_telemetry_proposals_and_facts(
    closing: tuple[dict[str, Any], Path],
) -> None:
    report, _ = closing
    counts = report["pipeline"]
    assert counts["streaming"] is False
    assert counts["reach_ins_on_return"] is True
    assert counts["symmetries"] == list(DEFAULT_SYMMETRIES)
    assert counts["positions"] > 60
    assert counts["proposals"] >= 1
    assert counts["classified"] >= 1
    assert counts["facts"] == counts["classified"]  # every clip is called a grasp
    assert counts["streamed"] == 0
    assert counts["carry_model"] is None
    assert counts["held"] == 0
    assert report["throughput"]["stage_s"]["carry"] == 0


def test_the_carry_witness_reads_every_crop_when_given_its_model(
    run_dir: Path, grasping_model: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["sim", "evaluate", str(run_dir), "--model", str(POSE_MODEL)]
    argv += ["--activity-model", str(grasping_model), "--carry-model", str(CARRY_MODEL)]
    report = evaluate_json([*argv, "--json", "--quiet"], capsys)
    counts = report["pipeline"]
    assert counts["carry_model"] == "carry.onnx"
    assert report["throughput"]["stage_s"]["carry"] > 0
    assert counts["witnessed"] + counts["witness_none"] <= counts["held"]


def test_the_folded_facts_are_mes_registrations_and_well_formed_detected_primitives(
    closing: tuple[dict[str, Any], Path], run_dir: Path
) -> None:
    report, out = closing
    facts = [parse_fact(json.loads(line)) for line in out.read_text().splitlines()]
    site = load_site(run_dir / "site.yaml")
    true_lines = (run_dir / "truth" / "facts.jsonl").read_text().splitlines()
    true_facts = [parse_fact(json.loads(line)) for line in true_lines]
    registered = [f for f in true_facts if f.type == "WorkpieceRegistered"]
    assert [f for f in facts if f.type == "WorkpieceRegistered"] == registered
    observed = [f for f in facts if isinstance(f, ActivityObserved)]
    assert len(observed) == report["pipeline"]["facts"]
    assert len({f.event_id for f in observed}) == len(observed)
    true_observed = {f.event_id for f in true_facts if f.type == "ActivityObserved"}
    assert not true_observed & {f.event_id for f in observed}
    for fact in observed:
        assert fact.id == keyed_event_id(site.name, fact.crane, "ActivityObserved", fact.time)
        assert fact.crane in site.crane_ids
        assert fact.activity == "grasp"
        assert fact.confidence is not None
        assert fact.confidence > 0.9
        assert fact.recorded is not None
        assert fact.recorded >= fact.time
    assert [f.time for f in facts] == sorted(f.time for f in facts)
    events = report["events"]
    assert events["detected"]["Incoming"] == events["truth"]["Incoming"] == len(registered)


def test_the_true_handlings_are_counted_by_how_many_cameras_showed_their_crane(
    closing: tuple[dict[str, Any], Path],
) -> None:
    # the short run ends before its first handling: nothing to count, and nothing invented
    # (which cameras show a crane at an instant: tests/unit/test_recording_views.py)
    report, _ = closing
    truth = report["events"]["truth"]
    assert truth.get("Grasp", 0) + truth.get("Release", 0) == 0
    assert report["events"]["truth_handlings_by_views"] == {"0": 0}
    assert report["crane_eda_by_place"] == {"tolerances_s": [10.0, 33.0], "places": []}


def test_the_trace_holds_every_position_and_every_classification(
    closing: tuple[dict[str, Any], Path], run_dir: Path
) -> None:
    report, out = closing
    trace = out.parent
    positions = [
        parse_fact(json.loads(line))
        for line in (trace / "telemetry.jsonl").read_text().splitlines()
    ]
    assert len(positions) == report["pipeline"]["positions"]
    assert {p.type for p in positions} == {"CranePosition"}
    classified = [
        json.loads(line) for line in (trace / "classifications.jsonl").read_text().splitlines()
    ]
    assert len(classified) == report["pipeline"]["classified"]
    for record in classified:
        assert record["activity"] == "grasp"
        assert record["start"] <= record["end"]
        assert set(record["views"]) <= {c.id for c in load_site(run_dir / "site.yaml").cameras}
        assert record["views"]


def test_the_written_facts_replay(
    closing: tuple[dict[str, Any], Path], run_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _, out = closing
    assert main(["replay", str(out), "--site", str(run_dir / "site.yaml")]) == 0
    state = json.loads(capsys.readouterr().out)
    assert set(state["workpieces"]) == {"WP1", "WP2", "WP3"}


def test_streaming_emits_no_fact_twice(
    run_dir: Path, grasping_model: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    # The short run's cranes never lower their grippers, so the site's handling gate would hold
    # streaming back altogether: this copy of the run has no gate.
    ungated = tmp_path / run_dir.name
    shutil.copytree(run_dir, ungated)
    site_file = ungated / "site.yaml"
    text = site_file.read_text()
    assert "handling_height_mm" in text
    site_file.write_text(
        "\n".join(line for line in text.splitlines() if "handling_height_mm" not in line) + "\n"
    )
    run_dir = ungated
    argv = ["sim", "evaluate", str(run_dir), "--model", str(POSE_MODEL), "--quiet", "--json"]
    argv += ["--activity-model", str(grasping_model), "--streaming", "--stream-min-fixes", "4"]
    # reach-ins at the close, as before reach-ins on return: streaming alone emits early
    report = evaluate_json([*argv, "--no-corrections", "--reach-ins-at-close"], capsys)
    counts = report["pipeline"]
    assert counts["streaming"] is True
    assert counts["reach_ins_on_return"] is False
    assert counts["streaming_checks"] >= 1
    assert counts["streamed"] >= 1
    assert counts["facts"] <= counts["proposals"]
    assert report["corrections"] == {
        "enabled": False,
        "delay_s": None,
        "count": 0,
        "to_idle": 0,
        "to_holding": 0,
        "suggestions": {
            "checked": 0,
            "first_right": 0,
            "first_right_share": None,
            "top3_right_share": None,
            "none_offered": 0,
            "checks": [],
        },
    }
    detected = report["events"]["detected"]
    assert "RecoverIdle" not in detected
    assert "RecoverHolding" not in detected


def test_every_error_is_corrected_once_by_the_twin_operator_after_its_delay(
    closing: tuple[dict[str, Any], Path],
) -> None:
    report, out = closing
    facts = [parse_fact(json.loads(line)) for line in out.read_text().splitlines()]
    recovered = [f for f in facts if isinstance(f, CraneRecovered)]
    fixes = report["corrections"]
    assert fixes["enabled"] is True
    assert fixes["delay_s"] == 15
    # A model that calls every clip a grasp makes the crane grasp while holding: Fails.
    assert report["events"]["detected"].get("Fail", 0) >= 1
    assert fixes["count"] == len(recovered) >= 1
    assert fixes["to_idle"] + fixes["to_holding"] == fixes["count"]
    detected = report["events"]["detected"]
    assert detected.get("RecoverIdle", 0) + detected.get("RecoverHolding", 0) == len(recovered)
    assert {f.by for f in recovered} == {"twin-operator"}
    assert all(f.reason for f in recovered)
    offered = fixes["suggestions"]  # the API's suggestions were asked at every correction
    assert offered["checked"] == fixes["count"]
    assert 0 <= offered["first_right"] <= offered["checked"]
    assert offered["first_right_share"] == round(offered["first_right"] / offered["checked"], 3)
    checks = offered["checks"]
    assert [(c["crane"], c["right"]["to"]) for c in checks] == [(f.crane, f.to) for f in recovered]
    assert sum(1 for c in checks if c["rank"] == 1) == offered["first_right"]


def test_missing_inputs_are_refused_naming_the_file(
    run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "nowhere"
    assert main(["sim", "evaluate", str(missing)]) == 2
    assert f"{missing}: no such run folder" in capsys.readouterr().err

    model = tmp_path / "absent-activity.onnx"
    argv = ["sim", "evaluate", str(run_dir), "--model", str(POSE_MODEL)]
    assert main([*argv, "--activity-model", str(model)]) == 2
    assert str(model) in capsys.readouterr().err

    pose = tmp_path / "absent-pose.onnx"
    assert main(["sim", "evaluate", str(run_dir), "--model", str(pose)]) == 2
    assert str(pose) in capsys.readouterr().err

    (tmp_path / "cameras").mkdir()
    assert main(["sim", "evaluate", str(tmp_path)]) == 2
    assert str(tmp_path / "site.yaml") in capsys.readouterr().err

    carry = tmp_path / "absent-carry.onnx"
    assert main([*argv, "--carry-model", str(carry)]) == 2
    assert f"{carry}: no such carry model" in capsys.readouterr().err

    assert main([*argv, "--symmetries", "mirror,sideways"]) == 2
    assert "--symmetries: symmetries 'mirror,sideways'" in capsys.readouterr().err


def test_outputs_that_cannot_be_written_are_refused_before_the_run(
    run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # each refusal comes at once, naming the option and the path: the run never starts
    argv = ["sim", "evaluate", str(run_dir), "--model", str(POSE_MODEL), "--quiet"]
    a_file = tmp_path / "a-file"
    a_file.write_text("kept\n")
    refusals = {
        ("--out", str(tmp_path)): f"--out {tmp_path}: is a folder, not a file",
        ("--out", str(a_file / "facts.jsonl")): f"{a_file} is not a folder",
        ("--trace", str(a_file)): f"--trace {a_file}: not a folder",
        ("--trace", str(a_file / "trace")): f"{a_file} is not a folder",
    }
    for option, reason in refusals.items():
        assert main([*argv, *option]) == 2
        assert reason in capsys.readouterr().err
    assert a_file.read_text() == "kept\n"


def test_latency_is_split_into_the_wait_for_the_proposal_and_the_processing() -> None:
    start = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)

    def at(s: float) -> datetime:
        return start + timedelta(seconds=s)

    truth = [DerivedEvent(type="Grasp", time=at(10), crane="crane-1", workpiece="WP1")]
    derived = [
        DerivedEvent(type="Grasp", time=at(12), crane="crane-1", workpiece="WP1"),
        DerivedEvent(type="Grasp", time=at(14), crane="crane-2", workpiece="WP2"),
    ]
    fact = ActivityObserved(time=at(12), crane="crane-1", activity="grasp", x=0, y=0, z=0)
    decision = Decision(
        crane="crane-1",
        start=at(5),
        end=at(29),
        cameras=("c1",),
        activity="grasp",
        confidence=0.9,
        closed_at=at(30),
        processing_s=0.5,
        clip_s=0.1,
        classification_s=0.05,
        streaming=False,
    )
    [row] = latency_rows(truth, derived, [(fact, decision)], 33.0)
    assert row.proposal_wait_s == pytest.approx(20.0)
    assert row.perception_s == pytest.approx(0.35)
    assert (row.clip_s, row.classification_s) == (0.1, 0.05)
    assert row.end_to_end_s == pytest.approx(20.5)
    assert latency_rows(truth, derived, [(fact, decision)], 1.0) == []
