"""``forgetrace replay``: the contract other tools rely on (DESIGN.md, "Command line contracts")."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from backend.cli.main import main

WP11 = [
    {"type": "WorkpieceRegistered", "time": "2024-10-01T06:00:00.000Z", "workpiece": "WP11",
     "x": 6000, "y": 20000},
    {"type": "ActivityObserved", "time": "2024-10-01T06:10:00.000Z", "crane": "crane-1",
     "activity": "grasp", "x": 6100, "y": 19800, "z": 900},
    {"type": "CranePosition", "time": "2024-10-01T06:10:30.000Z", "crane": "crane-1",
     "x": 30000, "y": 12000, "z": 3000},
    {"type": "ActivityObserved", "time": "2024-10-01T06:11:30.000Z", "crane": "crane-1",
     "activity": "release", "x": 62000, "y": 17000, "z": 900},
]  # fmt: skip


def write_lines(path: Path, objects: list[dict[str, Any]], extra: str = "") -> Path:
    path.write_text("".join(json.dumps(o) + "\n" for o in objects) + extra, encoding="utf-8")
    return path


def replay(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> tuple[int, dict[str, Any] | None, str]:
    code = main(["replay", *argv])
    captured = capsys.readouterr()
    return code, (json.loads(captured.out) if captured.out else None), captured.err


def test_prints_the_state_at_the_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, state, err = replay([str(write_lines(tmp_path / "f.jsonl", WP11))], capsys)
    assert (code, err) == (0, "")
    assert state == {
        "at": "2024-10-01T06:11:30.000Z",
        "cranes": {
            "crane-1": {"state": "Idle", "workpiece": None, "x": 62000.0, "y": 17000.0, "z": 900.0},
            "crane-2": {"state": "Idle", "workpiece": None, "x": None, "y": None, "z": None},
        },
        "workpieces": {
            "WP11": {"state": "Placed", "crane": None, "x": 62000.0, "y": 17000.0, "z": 900.0,
                     "region": "forging"},
        },
    }  # fmt: skip


def test_at_a_past_instant_a_carried_workpiece_is_where_its_crane_was(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    facts = write_lines(tmp_path / "f.jsonl", WP11)
    code, state, _ = replay([str(facts), "--at", "2024-10-01T08:10:45+02:00"], capsys)
    assert code == 0
    assert state is not None
    assert state["at"] == "2024-10-01T06:10:45.000Z"
    assert state["workpieces"]["WP11"] == {
        "state": "Carried", "crane": "crane-1", "x": 30000.0, "y": 12000.0, "z": 3000.0,
        "region": "yard",
    }  # fmt: skip


def test_writes_the_derived_events(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "derived.jsonl"
    code, _, _ = replay(
        [str(write_lines(tmp_path / "f.jsonl", WP11)), "--derived", str(out)], capsys
    )
    assert code == 0
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert [(e["type"], e.get("workpiece")) for e in lines] == [
        ("Incoming", "WP11"),
        ("Grasp", "WP11"),
        ("Release", "WP11"),
    ]
    assert lines[1] == {
        "type": "Grasp", "time": "2024-10-01T06:10:00.000Z", "crane": "crane-1",
        "workpiece": "WP11", "x": 6100.0, "y": 19800.0, "z": 900.0,
    }  # fmt: skip


def test_folds_in_time_order_whatever_the_file_order(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ordered = replay([str(write_lines(tmp_path / "a.jsonl", WP11))], capsys)
    shuffled = replay([str(write_lines(tmp_path / "b.jsonl", WP11[::-1]))], capsys)
    assert ordered == shuffled


def test_rejected_facts_are_reported_with_their_line_and_skipped(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    twice = [*WP11, {**WP11[0], "time": "2024-10-01T06:20:00.000Z"}]
    code, state, err = replay([str(write_lines(tmp_path / "f.jsonl", twice))], capsys)
    assert code == 0
    assert state is not None
    assert state["workpieces"]["WP11"]["region"] == "forging"
    assert err == f"{tmp_path / 'f.jsonl'}:5: rejected: workpiece WP11 is already registered\n"


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ('{"type": "ActivityObserved", "time": \n', "line 5: malformed JSON"),
        ('{"type": "Teleported", "time": "2024-10-01T07:00:00Z"}\n',
         "line 5: unknown event type 'Teleported'"),
        ('{"type": "Grasp", "time": "2024-10-01T07:00:00Z"}\n',
         "line 5: 'Grasp' is a derived event"),
        ('{"type": "ActivityObserved", "time": "2024-10-01T07:00:00Z", "crane": "crane-1", '
         '"activity": "lift", "x": 1, "y": 2, "z": 3}\n', "line 5: ActivityObserved: activity"),
        ('{"type": "WorkpieceRegistered", "time": "2024-10-01T07:00:00", "workpiece": "W", '
         '"x": 1, "y": 2}\n', "line 5: WorkpieceRegistered: time"),
        ('[1, 2]\n', "line 5: expected a JSON object"),
    ],
    ids=["malformed-json", "unknown-type", "derived-type", "bad-activity", "naive-time",
         "not-an-object"],
)  # fmt: skip
def test_a_bad_line_exits_2_naming_the_file_and_the_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: str, message: str
) -> None:
    facts = write_lines(tmp_path / "f.jsonl", WP11, extra)
    code, state, err = replay([str(facts)], capsys)
    assert (code, state) == (2, None)
    assert str(facts) in err
    assert message in err


def test_a_site_file_with_a_typo_names_the_file_and_the_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    shipped = Path(__file__).parents[2] / "backend" / "sites" / "paper-shop.yaml"
    site = tmp_path / "site.yaml"
    site.write_text(shipped.read_text().replace("delta_mm: 800", "delta_mn: 800"))
    facts = write_lines(tmp_path / "f.jsonl", WP11)
    code, _, err = replay([str(facts), "--site", str(site)], capsys)
    assert code == 2
    assert f"{site}:" in err
    assert "thresholds.delta_mn: unknown field" in err


def test_the_site_decides_delta(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    shipped = Path(__file__).parents[2] / "backend" / "sites" / "paper-shop.yaml"
    site = tmp_path / "tight.yaml"
    site.write_text(shipped.read_text().replace("delta_mm: 800", "delta_mm: 100"))
    facts = write_lines(tmp_path / "f.jsonl", WP11[:2])
    _, state, _ = replay([str(facts), "--site", str(site)], capsys)
    assert state is not None
    assert state["cranes"]["crane-1"]["state"] == "Error"


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["missing.jsonl"], "missing.jsonl: no such file"),
        (["{facts}", "--at", "noon"], "--at: not an ISO 8601 time"),
    ],
)
def test_bad_arguments_exit_2_with_a_message(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    facts = write_lines(tmp_path / "f.jsonl", WP11)
    argv = [a.replace("{facts}", str(facts)) for a in argv]
    code, _, err = replay(argv, capsys)
    assert code == 2
    assert message in err
