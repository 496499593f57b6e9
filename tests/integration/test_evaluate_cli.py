"""``forgetrace evaluate`` end to end: JSONL in, the DESIGN.md report out (eq. 12, Fig. 9, 10)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from backend.cli.main import main

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

TRUTH: list[dict[str, Any]] = [
    {
        "type": "Incoming",
        "time": "2024-10-01T06:00:00.000Z",
        "workpiece": "WP11",
        "x": 1.0,
        "y": 2.0,
    },
    {"type": "Grasp", "time": "2024-10-01T06:12:03.000Z", "crane": "crane-1", "workpiece": "WP11"},
    {
        "type": "Release",
        "time": "2024-10-01T06:14:00.000Z",
        "crane": "crane-1",
        "workpiece": "WP11",
        "x": 12345.0,
        "y": 6789.0,
    },
    {"type": "None", "time": "2024-10-01T06:15:00.000Z", "crane": "crane-1"},
]
DETECTED: list[dict[str, Any]] = [
    {
        "type": "Incoming",
        "time": "2024-10-01T06:00:00.000Z",
        "workpiece": "WP11",
        "x": 1.0,
        "y": 2.0,
    },
    {
        "type": "Grasp",
        "time": "2024-10-01T06:12:13.000Z",
        "crane": "crane-1",
        "workpiece": "WP11",
        "recorded": "2024-10-01T06:12:30.000Z",
    },
    {
        "type": "RecoverIdle",
        "time": "2024-10-01T06:14:02.000Z",
        "crane": "crane-1",
        "workpiece": "WP11",
        "x": 12645.0,
        "y": 7189.0,
        "recorded": "2024-10-01T06:14:20.000Z",
    },
]
EXPECTED_JSON = {
    "eda": {
        "crane": [
            {"tolerance_s": 0, "eda": 0.0},
            {"tolerance_s": 5, "eda": 0.5},
            {"tolerance_s": 10, "eda": 1.0},
            {"tolerance_s": 33, "eda": 1.0},
        ],
        "workpiece": [
            {"tolerance_s": 0, "eda": 0.333333},
            {"tolerance_s": 5, "eda": 0.666667},
            {"tolerance_s": 10, "eda": 1.0},
            {"tolerance_s": 33, "eda": 1.0},
        ],
    },
    "localization": {"count": 1, "mean_mm": 500.0, "std_mm": 0.0, "share_under_800mm": 1.0},
    "latency": {"count": 2, "median_s": 23.5, "p95_s": 26.65, "mean_s": 23.5},
}


def run_cli(argv: list[str]) -> int:
    """Run ``forgetrace <argv>`` in-process, through the real entry point."""
    return main(argv)


def write_jsonl(path: Path, objects: list[dict[str, Any]]) -> Path:
    path.write_text("".join(json.dumps(o) + "\n" for o in objects), encoding="utf-8")
    return path


@pytest.fixture
def files(tmp_path: Path) -> tuple[Path, Path]:
    return write_jsonl(tmp_path / "gt.jsonl", TRUTH), write_jsonl(tmp_path / "dt.jsonl", DETECTED)


def evaluate_json(
    truth: Path, detected: Path, capsys: pytest.CaptureFixture[str], *extra: str
) -> Any:
    code = run_cli(
        ["evaluate", "--truth", str(truth), "--detected", str(detected), "--json", *extra]
    )
    out = capsys.readouterr().out
    assert code == 0
    return json.loads(out)


def test_json_report_follows_the_contract(
    files: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    assert evaluate_json(*files, capsys, "--tolerances", "0,5,10,33") == EXPECTED_JSON


def test_default_tolerances_are_0_to_60_s_in_steps_of_1_s(
    files: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    report = evaluate_json(*files, capsys)
    for kind in ("crane", "workpiece"):
        assert [p["tolerance_s"] for p in report["eda"][kind]] == list(range(61))
    assert report["eda"]["crane"][9]["eda"] == 0.5
    assert report["eda"]["crane"][10]["eda"] == 1.0


def test_latency_is_null_without_recorded_times(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    truth = write_jsonl(tmp_path / "gt.jsonl", TRUTH)
    report = evaluate_json(truth, truth, capsys, "--tolerances", "0")
    assert report["latency"] is None
    assert report["eda"]["crane"] == [{"tolerance_s": 0, "eda": 1.0}]


def test_blank_lines_are_allowed_and_empty_files_are_valid(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    empty = tmp_path / "empty.jsonl"
    empty.write_text("\n\n", encoding="utf-8")
    report = evaluate_json(empty, empty, capsys, "--tolerances", "0")
    assert report == {
        "eda": {
            "crane": [{"tolerance_s": 0, "eda": 1.0}],
            "workpiece": [{"tolerance_s": 0, "eda": 1.0}],
        },
        "localization": {
            "count": 0,
            "mean_mm": None,
            "std_mm": None,
            "share_under_800mm": None,
        },
        "latency": None,
    }


def test_the_table_for_people(files: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    truth, detected = files
    assert run_cli(["evaluate", "--truth", str(truth), "--detected", str(detected)]) == 0
    out = capsys.readouterr().out
    rows = [line.split()[0] for line in out.splitlines() if "% (" in line]
    assert rows == ["0", "1", "2", "5", "10", "15", "20", "30", "33", "45", "60"]
    assert "100.0% (2/2)" in out
    assert "Localization at Release: 1 pair, mean 500.0 mm, std 0.0 mm, 100.0% under 800 mm" in out
    assert "Latency: 2 events, median 23.5 s, p95 26.6 s, mean 23.5 s" in out


def test_the_table_shows_every_tolerance_given(
    files: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    truth, detected = files
    argv = ["evaluate", "--truth", str(truth), "--detected", str(detected), "--tolerances", "3,7"]
    assert run_cli(argv) == 0
    out = capsys.readouterr().out
    assert [line.split()[0] for line in out.splitlines() if "% (" in line] == ["3", "7"]


@pytest.mark.parametrize(
    ("which", "line", "content", "complaint"),
    [
        ("detected", 3, "{not json", "malformed JSON"),
        ("truth", 2, json.dumps({"type": "Teleport", "time": "2024-10-01T06:00:00Z"}), "Teleport"),
        ("truth", 4, json.dumps({"type": "Grasp", "time": "yesterday"}), "time"),
        (
            "detected",
            1,
            json.dumps({"type": "Grasp", "time": "2024-10-01T06:00:00Z", "x": "?"}),
            "x",
        ),
        ("detected", 2, json.dumps(["Grasp"]), "JSON object"),
    ],
    ids=["malformed JSON", "unknown type", "invalid time", "invalid coordinate", "not an object"],
)
def test_a_bad_line_is_an_error_naming_the_file_and_the_line(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    which: str,
    line: int,
    content: str,
    complaint: str,
) -> None:
    paths = {"truth": tmp_path / "gt.jsonl", "detected": tmp_path / "dt.jsonl"}
    for name, events in (("truth", TRUTH), ("detected", DETECTED)):
        lines = [json.dumps(e) for e in events]
        if name == which:
            lines[line - 1] = content
        paths[name].write_text("\n".join(lines) + "\n", encoding="utf-8")
    argv = ["evaluate", "--truth", str(paths["truth"]), "--detected", str(paths["detected"])]
    assert run_cli([*argv, "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert f"{paths[which]}: line {line}: " in captured.err
    assert complaint in captured.err


def test_a_missing_file_is_an_error_naming_it(
    files: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "nowhere.jsonl"
    assert run_cli(["evaluate", "--truth", str(files[0]), "--detected", str(missing)]) == 2
    assert f"{missing}: no such file" in capsys.readouterr().err


def test_a_file_that_is_not_utf8_is_an_error(
    files: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    binary = tmp_path / "binary.jsonl"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    assert run_cli(["evaluate", "--truth", str(binary), "--detected", str(files[1])]) == 2
    assert f"{binary}: not UTF-8 text" in capsys.readouterr().err


@pytest.mark.parametrize("tolerances", ["", "5,x", "-1", "inf", "nan", "0,,5"])
def test_bad_tolerances_are_a_usage_error(
    files: tuple[Path, Path], capsys: pytest.CaptureFixture[str], tolerances: str
) -> None:
    argv = ["evaluate", "--truth", str(files[0]), "--detected", str(files[1])]
    with pytest.raises(SystemExit) as exit_info:
        run_cli([*argv, "--tolerances", tolerances])
    assert exit_info.value.code == 2
    assert "--tolerances" in capsys.readouterr().err


def test_plot_writes_a_png(
    files: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    figure = tmp_path / "validation.png"
    report = evaluate_json(*files, capsys, "--plot", str(figure))
    assert report == evaluate_json(*files, capsys)  # plotting changes nothing printed
    data = figure.read_bytes()
    assert data.startswith(PNG_SIGNATURE)
    assert len(data) > 10_000


def test_plot_without_localization_pairs_still_draws(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    empty = write_jsonl(tmp_path / "empty.jsonl", [])
    figure = tmp_path / "empty.png"
    evaluate_json(empty, empty, capsys, "--plot", str(figure))
    assert figure.read_bytes().startswith(PNG_SIGNATURE)


def test_plot_into_a_missing_folder_is_an_error(
    files: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    figure = tmp_path / "no" / "such" / "folder" / "fig.png"
    argv = [
        "evaluate",
        "--truth",
        str(files[0]),
        "--detected",
        str(files[1]),
        "--plot",
        str(figure),
    ]
    assert run_cli(argv) == 2
    assert f"{figure}: cannot write the figure" in capsys.readouterr().err


def _console_script() -> str | None:
    beside_python = Path(sys.executable).with_name("forgetrace")
    return str(beside_python) if beside_python.exists() else shutil.which("forgetrace")


def test_the_installed_console_script(files: tuple[Path, Path]) -> None:
    script = _console_script()
    assert script is not None, "the forgetrace console script is not installed"
    argv = ["evaluate", "--truth", str(files[0]), "--detected", str(files[1])]
    result = subprocess.run(
        [script, *argv, "--json", "--tolerances", "0,5,10,33"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout) == EXPECTED_JSON
