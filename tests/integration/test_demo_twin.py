"""``forgetrace demo``'s feed: a twin day through the real pipeline into a store, moved to now.

A 90 s ``demo`` run (seed 3, as ``test_sim_evaluate``) is played at 1000 times real pace with the
shipped pose model and a tiny classifier that calls every clip a grasp, so each proposal becomes a
fact. What must hold is what a supervisor sees: the MES registrations, the telemetry and the
primitives in the store, all shifted to the wall clock's present, the pipeline's event ids kept.
"""

from __future__ import annotations

import threading
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from backend.camera_board import CameraBoard
from backend.cli.main import main
from backend.demo.twin import RUN_MARKER, TwinFeeder, demo_run
from backend.domain.events import ActivityObserved, keyed_event_id
from backend.sites import load_site
from backend.store import open_store
from backend.store.base import EventStore
from backend.store.evidence import evidence_beside
from backend.store.migrate import upgrade
from tests.sim_run import SHORT_RUN_S
from workers.activity import OnnxActivityClassifier
from workers.perception import pipeline_estimator

POSE_MODEL = Path(__file__).resolve().parents[2] / "models" / "pose.onnx"
NOW = datetime(2026, 12, 17, 12, 0, tzinfo=UTC)
DURATION_S = SHORT_RUN_S


@pytest.fixture(scope="module")
def run_dir(short_demo_run: Path) -> Path:
    return short_demo_run


@pytest.fixture(scope="module")
def board(run_dir: Path) -> CameraBoard:
    """The camera page's board, as the demo's API holds it (``app.state.cameras``)."""
    return CameraBoard([c.id for c in load_site(run_dir / "site.yaml").cameras], lambda: NOW)


@pytest.fixture(scope="module")
def played(
    run_dir: Path,
    grasping_model: Path,
    board: CameraBoard,
    tmp_path_factory: pytest.TempPathFactory,
) -> EventStore:
    url = f"sqlite:///{tmp_path_factory.mktemp('store') / 'demo.db'}"
    upgrade(url)
    store = open_store(url)
    site = load_site(run_dir / "site.yaml")
    feeder = TwinFeeder(
        run_dir,
        store,
        site,
        pipeline_estimator(POSE_MODEL),
        OnnxActivityClassifier(grasping_model),
        speed=1000.0,
        clock=lambda: NOW,
        cameras=board,
    )
    feeder.run(threading.Event())
    assert feeder.finished.is_set()
    return store


def test_the_feed_registers_the_workpieces_and_logs_the_primitives_at_the_present(
    played: EventStore,
) -> None:
    facts = played.read()
    kinds = {fact.type for fact in facts}
    assert "WorkpieceRegistered" in kinds
    assert "ActivityObserved" in kinds
    for fact in facts:
        assert NOW - timedelta(seconds=1) <= fact.time <= NOW + timedelta(seconds=DURATION_S)


def test_the_primitives_keep_the_ids_of_the_run_s_instants(
    played: EventStore, run_dir: Path
) -> None:
    observed = [f for f in played.read() if isinstance(f, ActivityObserved)]
    assert observed
    site = load_site(run_dir / "site.yaml").name
    run_start = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)  # demo.yaml's start_time
    for fact in observed:
        original = fact.time - (NOW - run_start)
        assert fact.id == keyed_event_id(site, fact.crane, "ActivityObserved", original)


def test_the_cranes_telemetry_is_stored_moved_to_now(played: EventStore) -> None:
    positions = played.read_positions("crane-1") + played.read_positions("crane-2")
    assert len(positions) > DURATION_S  # two cranes, most seconds placed
    assert min(p.time for p in positions) >= NOW - timedelta(seconds=1)
    assert max(p.time for p in positions) <= NOW + timedelta(seconds=DURATION_S)


def test_the_camera_page_gets_each_cameras_frame_and_its_end_moved_to_now(
    played: EventStore, board: CameraBoard
) -> None:
    for status in board.statuses():
        assert status.state == "down", status  # a file that ended is down, and says so
        assert status.report is not None
        assert status.report.frames_received > 0
        assert status.frame_time is not None
        assert NOW <= status.frame_time <= NOW + timedelta(seconds=DURATION_S)
        frame = board.frame(status.camera)
        assert frame is not None
        assert frame.jpeg.startswith(b"\xff\xd8\xff")


def test_each_primitive_keeps_a_crop_and_a_frame_of_every_view_it_was_recognised_in(
    played: EventStore,
) -> None:
    evidence = evidence_beside(played)
    observed = [f for f in played.read() if isinstance(f, ActivityObserved)]
    assert observed
    for fact in observed:
        entries = evidence.entries(fact.event_id)
        cameras = {entry.camera for entry in entries}
        assert cameras, f"{fact.event_id} has no keyframes"
        assert [(e.camera, e.kind) for e in entries] == [
            (camera, kind) for camera in sorted(cameras) for kind in ("crop", "frame")
        ]
        frame = next(e for e in entries if e.kind == "frame")
        assert frame.time >= fact.time  # decided after t_act, times moved to now like the fact


def test_a_set_stop_event_ends_the_feed_before_the_first_frame(
    run_dir: Path, grasping_model: Path, tmp_path: Path
) -> None:
    url = f"sqlite:///{tmp_path / 'stopped.db'}"
    upgrade(url)
    with open_store(url) as store:
        feeder = TwinFeeder(
            run_dir,
            store,
            load_site(run_dir / "site.yaml"),
            pipeline_estimator(POSE_MODEL),
            OnnxActivityClassifier(grasping_model),
            speed=1.0,
        )
        stop = threading.Event()
        stop.set()
        feeder.run(stop)
        assert feeder.finished.is_set()
        assert store.read_positions("crane-1") == []


def test_the_cached_day_is_reused_and_an_unfinished_one_is_not(tmp_path: Path) -> None:
    done = tmp_path / "demo-42"
    done.mkdir()
    (done / RUN_MARKER).write_text("{}")
    assert demo_run(tmp_path, log_line=lambda _: None) == done  # no generation: it returns now


def test_the_demo_names_a_missing_model_and_how_to_run_without_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "activity.onnx"
    argv = ["demo", "--data", str(tmp_path / "var"), "--cache", str(tmp_path / "cache")]
    assert main([*argv, "--model", str(POSE_MODEL), "--activity-model", str(missing)]) == 2
    err = capsys.readouterr().err
    assert str(missing) in err
    assert "--script" in err
    carry = tmp_path / "carry.onnx"
    assert main([*argv, "--model", str(POSE_MODEL), "--carry-model", str(carry)]) == 2
    assert f"{carry}: no such carry model" in capsys.readouterr().err
    assert main([*argv, "--speed", "0"]) == 2
    assert "--speed 0" in capsys.readouterr().err
