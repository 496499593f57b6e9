"""``forgetrace sim generate`` end to end: a run folder as the contract says, read by the product.

A short ``demo`` run (200 s of shop time, three 640x480 cameras at 1 FPS, the scenario's
realism, a dropout on c2 and a freeze on c3 that crosses a render-segment boundary) is generated
twice with the same seed. The folder holds exactly the contract's layout; every video decodes
with OpenCV to one frame per second of shop time, with its frame log and annotations line for
line; the generated ``site.yaml`` loads and its homographies put the surveyed floor points
within 2 px of where the true camera sees them; the same seed gives the same truth and the same
decoded frames (H.264 from x264 is deterministic, so the MP4 files are byte-identical too); the
product's replay over the truth's facts with the generated site scores EDA 1.0 at 0 s.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from backend.cli.main import main
from backend.cli.sim import parse_duration
from backend.domain.calibration import apply_homography
from backend.domain.survey import parse_survey
from backend.sites import default_site, load_site
from sim.camera import PinholeCamera
from sim.effects import Realism
from sim.generate import GenerateReport, camera_realism, generate, segment_frames, segment_jobs
from sim.operations import simulate
from sim.render import Renderer
from sim.scenario import CameraWindow, Faults, Scenario, load_scenario, site_for

DURATION_S = 200
SEGMENT = 120
SEED = 7
CAMERAS = ("c1", "c2", "c3")
DROPPED = range(50, 60)
FROZEN = range(115, 130)
"""c3's freeze starts in the first segment and runs into the second (frames 120..)."""
TRUTH_FILES = (
    "events.jsonl",
    "facts.jsonl",
    "cranes.jsonl",
    "workpieces.jsonl",
    "intervals.jsonl",
    "cameras.json",
    "survey.yaml",
    "calibration_report.json",
)


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    demo = load_scenario("demo")
    faults = Faults(
        dropouts=(CameraWindow(camera="c2", start_s=DROPPED.start, duration_s=len(DROPPED)),),
        frozen=(CameraWindow(camera="c3", start_s=FROZEN.start, duration_s=len(FROZEN)),),
    )
    return demo.model_copy(update={"faults": faults})


def run_into(scenario: Scenario, folder: Path) -> GenerateReport:
    return generate(scenario, SEED, DURATION_S, folder, workers=2, segment_frames=SEGMENT)


@pytest.fixture(scope="module")
def run(scenario: Scenario, tmp_path_factory: pytest.TempPathFactory) -> GenerateReport:
    return run_into(scenario, tmp_path_factory.mktemp("run"))


@pytest.fixture(scope="module")
def again(scenario: Scenario, tmp_path_factory: pytest.TempPathFactory) -> GenerateReport:
    return run_into(scenario, tmp_path_factory.mktemp("again"))


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines()]


def decoded(video: Path) -> Iterator[np.ndarray]:
    capture = cv2.VideoCapture(str(video))
    assert capture.isOpened(), video
    try:
        while True:
            ok, image = capture.read()
            if not ok:
                return
            yield image
    finally:
        capture.release()


def frames_digest(video: Path) -> str:
    sha = hashlib.sha256()
    for image in decoded(video):
        sha.update(image.tobytes())
    return sha.hexdigest()


def true_camera(entry: dict[str, Any], camera_id: str) -> PinholeCamera:
    return PinholeCamera(
        camera_id,
        entry["role"],
        entry["width_px"],
        entry["height_px"],
        np.array(entry["K"]),
        np.array(entry["R"]),
        np.array(entry["t"]),
        tuple(entry["distortion"]),
    )


def test_the_run_folder_holds_exactly_the_contract_layout(run: GenerateReport) -> None:
    found = {str(p.relative_to(run.run_dir)) for p in run.run_dir.rglob("*") if p.is_file()}
    expected = {"site.yaml", "run.json"}
    expected |= {f"cameras/{c}.mp4" for c in CAMERAS} | {
        f"cameras/{c}.frames.jsonl" for c in CAMERAS
    }
    expected |= {f"truth/{name}" for name in TRUTH_FILES}
    expected |= {f"truth/annotations/{c}.jsonl" for c in CAMERAS}
    assert found == expected
    manifest = json.loads((run.run_dir / "run.json").read_text(encoding="utf-8"))
    assert (manifest["scenario"], manifest["seed"], manifest["duration_s"]) == (
        "demo",
        SEED,
        DURATION_S,
    )
    assert manifest["start"] == "2024-10-01T06:00:00.000Z"
    assert [c["id"] for c in manifest["cameras"]] == list(CAMERAS)
    assert manifest["frames"] == 3 * DURATION_S
    assert set(manifest["stages_s"]) == {"simulate", "render", "assemble", "truth", "calibrate"}
    assert {"forgetrace", "python", "numpy", "opencv", "ffmpeg"} <= set(manifest["versions"])
    assert manifest["warnings"] == []


@pytest.mark.parametrize("camera_id", CAMERAS)
def test_each_video_decodes_to_one_frame_per_second_with_its_frame_log(
    run: GenerateReport, camera_id: str
) -> None:
    video = run.run_dir / "cameras" / f"{camera_id}.mp4"
    images = list(decoded(video))
    assert len(images) == DURATION_S
    assert images[0].shape == (480, 640, 3)
    log = read_jsonl(run.run_dir / "cameras" / f"{camera_id}.frames.jsonl")
    assert [r["frame"] for r in log] == list(range(DURATION_S))
    assert log[0]["time"] == "2024-10-01T06:00:00.000Z"
    assert log[-1]["time"] == "2024-10-01T06:03:19.000Z"
    dropped = {r["frame"] for r in log if r["status"] == "dropped"}
    frozen = {r["frame"] for r in log if r["status"] == "frozen"}
    assert dropped == (set(DROPPED) if camera_id == "c2" else set())
    assert frozen == (set(FROZEN) if camera_id == "c3" else set())
    for k in dropped:
        assert images[k].mean() < 2, "a dropped frame is black"
    if frozen:
        last_good = images[FROZEN.start - 1].astype(int)
        for k in FROZEN:  # across the segment boundary too: the segment was primed
            assert np.abs(images[k].astype(int) - last_good).mean() < 2.0


@pytest.mark.parametrize("camera_id", CAMERAS)
def test_annotations_line_up_with_the_frames(run: GenerateReport, camera_id: str) -> None:
    log = read_jsonl(run.run_dir / "cameras" / f"{camera_id}.frames.jsonl")
    records = read_jsonl(run.run_dir / "truth" / "annotations" / f"{camera_id}.jsonl")
    assert [(r["frame"], r["time"], r["status"]) for r in records] == [
        (r["frame"], r["time"], r["status"]) for r in log
    ]
    ok = [r for r in records if r["status"] == "ok"]
    assert all({a["class"] for a in r["annotations"]} <= {"crane", "door"} for r in ok)
    assert sum(1 for r in ok for a in r["annotations"] if a["class"] == "crane") > 0
    for r in records:
        if r["status"] == "dropped":
            assert r["annotations"] == []
        if r["status"] == "frozen":
            assert r["annotations"] == records[FROZEN.start - 1]["annotations"]
            assert r["offset_px"] == records[FROZEN.start - 1]["offset_px"]


def test_the_site_loads_and_maps_surveyed_floor_points_within_2px_of_the_true_pixel(
    run: GenerateReport,
) -> None:
    site = load_site(run.run_dir / "site.yaml")
    survey = parse_survey((run.run_dir / "truth" / "survey.yaml").read_text(encoding="utf-8"))
    truth = json.loads((run.run_dir / "truth" / "cameras.json").read_text(encoding="utf-8"))
    nominal = default_site()
    for camera_id in CAMERAS:
        camera = site.camera(camera_id)
        assert camera.homography != nominal.camera(camera_id).homography
        assert camera.projection is not None
        points = survey.cameras[camera_id].floor_points
        assert len(points) >= 20
        floor_mm = np.array([p.floor_mm for p in points])
        pixels = apply_homography(np.linalg.inv(camera.homography_matrix), floor_mm)
        seen, _ = true_camera(truth["cameras"][camera_id], camera_id).project(
            np.column_stack([floor_mm, np.zeros(len(floor_mm))])
        )
        assert np.linalg.norm(pixels - seen, axis=1).max() < 2.0, camera_id
    report = json.loads((run.run_dir / "truth" / "calibration_report.json").read_text())
    for camera_id in CAMERAS:
        fit = report["cameras"][camera_id]
        assert 0 < fit["reprojection_rms_px"] <= fit["reprojection_max_px"] < 5
        assert fit["true_pixel_max_px"] < 2.0


def test_the_same_seed_gives_the_same_truth_and_the_same_frames(
    run: GenerateReport, again: GenerateReport
) -> None:
    assert run.truth_digest == again.truth_digest
    for name in [*TRUTH_FILES, *(f"annotations/{c}.jsonl" for c in CAMERAS)]:
        a, b = run.run_dir / "truth" / name, again.run_dir / "truth" / name
        assert a.read_bytes() == b.read_bytes(), name
    assert (run.run_dir / "site.yaml").read_bytes() == (again.run_dir / "site.yaml").read_bytes()
    for camera_id in CAMERAS:
        a = run.run_dir / "cameras" / f"{camera_id}.mp4"
        b = again.run_dir / "cameras" / f"{camera_id}.mp4"
        assert frames_digest(a) == frames_digest(b), camera_id
        assert a.read_bytes() == b.read_bytes(), f"{camera_id}: x264 output differs"


def test_a_different_seed_gives_a_different_day(run: GenerateReport, scenario: Scenario) -> None:
    other = simulate(scenario, site_for(scenario), SEED + 1, DURATION_S)
    assert other.truth.digest() != run.truth_digest
    ours = read_jsonl(run.run_dir / "truth" / "events.jsonl")
    theirs = [json.loads(e.to_json_line()) for e in other.truth.events]
    assert [e["time"] for e in ours] != [e["time"] for e in theirs]


def test_perfect_perception_closes_the_loop_through_the_generated_site(
    run: GenerateReport, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    truth = run.run_dir / "truth"
    derived = tmp_path / "derived.jsonl"
    site = str(run.run_dir / "site.yaml")
    assert (
        main(["replay", str(truth / "facts.jsonl"), "--site", site, "--derived", str(derived)]) == 0
    )
    capsys.readouterr()
    events = read_jsonl(truth / "events.jsonl")
    assert {"Incoming", "Grasp", "Release"} <= {e["type"] for e in events}
    arguments = ["evaluate", "--truth", str(truth / "events.jsonl"), "--detected", str(derived)]
    assert main([*arguments, "--tolerances", "0", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["eda"]["crane"] == [{"tolerance_s": 0, "eda": 1.0}]
    assert report["eda"]["workpiece"] == [{"tolerance_s": 0, "eda": 1.0}]


def test_preview_writes_one_contact_sheet_per_camera(
    again: GenerateReport, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["sim", "preview", str(again.run_dir)]) == 0
    printed = capsys.readouterr().out.split()
    assert printed == [str(again.run_dir / "preview" / f"{c}.png") for c in CAMERAS]
    for path in printed:
        sheet = cv2.imread(path)
        assert sheet is not None
        assert sheet.shape[1] == 4 * 320


def test_a_generated_run_exports_to_a_yolo_pose_dataset(
    again: GenerateReport, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "pose"
    assert (
        main(["sim", "export", str(again.run_dir), "--format", "yolo-pose", "--out", str(out)]) == 0
    )
    summary = json.loads(capsys.readouterr().out)
    images = sorted((out / "images" / "train").iterdir())
    assert len(images) > 0
    assert summary["images"]["train"] == len(images)
    assert (out / "data.yaml").is_file()


def test_segments_render_exactly_what_one_uninterrupted_camera_renders(tmp_path: Path) -> None:
    demo = load_scenario("demo")
    site = site_for(demo)
    snapshots = simulate(demo, site, 1, 40).snapshots
    spec = demo.camera_layout.cameras[2]
    camera = spec.pinhole()
    faulty = {camera.camera_id: Realism(dropouts=((3.0, 6.0),), frozen=((8.0, 14.0),))}
    renderer = Renderer(site, [camera], faulty, seed=1, start=demo.start_time)
    whole = [renderer.render(s)[camera.camera_id] for s in snapshots]
    one_camera = demo.model_copy(
        update={"camera_layout": demo.camera_layout.model_copy(update={"cameras": (spec,)})}
    )
    jobs = segment_jobs(one_camera, site, [camera], faulty, 1, snapshots, tmp_path, 10)
    assert [job.first_frame for job in jobs] == [0, 10, 20, 30]
    pieces = [frame for job in jobs for frame in segment_frames(job)]
    assert [f.status for f in pieces] == [f.status for f in whole]
    for a, b in zip(pieces, whole, strict=True):
        assert np.array_equal(a.image, b.image), a.time
        assert a.annotations == b.annotations


def test_scenario_realism_maps_onto_the_renderers_knobs() -> None:
    paper = load_scenario("paper")
    realism = camera_realism(paper)
    assert set(realism) == {"c1", "c2", "c3"}
    c2, c3 = realism["c2"], realism["c3"]
    assert (c2.sensor_noise_sigma, c2.jpeg_quality, c2.glare) == (3.0, 70, 0.6)
    assert (c2.flicker, c2.drift, c2.drift_period_s) == (0.03, 0.10, 7200)
    assert c2.dropouts == ((5400, 5520),)
    assert c3.frozen == ((12600, 12660),)
    assert realism["c1"].dropouts == ()
    assert realism["c1"].frozen == ()
    assert len(c2.occluders) == 2


@pytest.mark.parametrize(
    ("text", "seconds"),
    [("2h", 7200.0), ("90m", 5400.0), ("45s", 45.0), ("7200", 7200.0), ("1.5h", 5400.0)],
)
def test_durations_are_hours_minutes_or_seconds(text: str, seconds: float) -> None:
    assert parse_duration(text) == seconds


@pytest.mark.parametrize("text", ["", "0", "0m", "-5m", "2 hours", "h", "5x", "1h30m"])
def test_bad_durations_are_refused(text: str) -> None:
    with pytest.raises(ValueError, match="duration"):
        parse_duration(text)


def test_the_cli_refuses_a_folder_in_use_unless_forced(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"

    def generate_cli(duration: str, *extra: str) -> int:
        return main(["sim", "generate", "--scenario", "demo", "--seed", "1", "--duration",
                     duration, "--out", str(out), "--workers", "1", "--quiet", *extra])  # fmt: skip

    assert generate_cli("10s") == 0
    assert "10 frames" in capsys.readouterr().out
    assert len(read_jsonl(out / "cameras" / "c1.frames.jsonl")) == 10
    (out / "notes.txt").write_text("keep me")
    (out / "preview").mkdir()
    assert generate_cli("5s") == 2
    assert "not empty" in capsys.readouterr().err
    assert generate_cli("5s", "--force") == 0
    assert len(read_jsonl(out / "cameras" / "c1.frames.jsonl")) == 5
    assert (out / "notes.txt").read_text() == "keep me"
    assert not (out / "preview").exists()


def test_the_cli_names_the_known_scenarios_and_refuses_a_bad_duration(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = str(tmp_path / "run")
    assert main(["sim", "generate", "--scenario", "nope", "--seed", "1", "--out", out]) == 2
    assert "known: demo, handling, paper" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        main(["sim", "generate", "--scenario", "demo", "--seed", "1", "--duration", "2 days",
              "--out", out])  # fmt: skip
    assert exit_info.value.code == 2
    assert "not a duration" in capsys.readouterr().err
    assert main(["sim", "preview", str(tmp_path)]) == 2
    assert "not a generated run" in capsys.readouterr().err
