"""`forgetrace ingest` as a real process against the real API (uvicorn in a thread, SQLite).

The site file names the twin run's videos as its cameras' sources (``tests.support.
twin_fixtures``: 90 s, three proposals); the pipeline runs embedded; telemetry and facts go to
the ingest API with a worker token. What the store ends up with is compared with what the
pipeline produces over the same videos in process (``replay_pipeline``): the same facts, with
the same ids, and the same telemetry, exactly once.

- The backend is stopped while ingest runs and started again: the batches made meanwhile wait
  in the spool and go out when it is back; nothing is lost or doubled, each fact's keyframes
  included.
- SIGTERM stops ingest cleanly at real pace: exit 0, the spool delivered, what was stored is
  what the pipeline had produced up to then. Meanwhile the camera page's board shows every
  camera live, with a frame of its own size.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from backend.domain.site import Site
from backend.sites import load_site
from backend.store import EventStore, open_store
from backend.store.evidence import evidence_beside
from backend.store.migrate import upgrade
from tests.support.live_backend import LiveBackend, serving_with_token, wait_until
from tests.support.twin_fixtures import (
    fact_rows,
    position_rows,
    replay_pipeline,
)
from workers.activity import OnnxActivityClassifier
from workers.perception import pipeline_estimator
from workers.sinks import CollectingSink

ROOT = Path(__file__).resolve().parents[2]
POSE_MODEL = ROOT / "models" / "pose.onnx"
FORGETRACE = [sys.executable, "-m", "backend.cli.main"]


@pytest.fixture(scope="module")
def run(short_demo_run: Path) -> Path:
    return short_demo_run


@pytest.fixture(scope="module")
def activity_model(grasping_model: Path) -> Path:
    return grasping_model


@pytest.fixture(scope="module")
def site(run: Path) -> Site:
    return load_site(run / "site.yaml")


@pytest.fixture(scope="module")
def uninterrupted(run: Path, activity_model: Path) -> CollectingSink:
    """What the pipeline produces over the run's videos, in process."""
    return replay_pipeline(
        run, pipeline_estimator(POSE_MODEL), OnnxActivityClassifier(activity_model)
    )


@pytest.fixture
def site_file(run: Path, tmp_path: Path) -> Path:
    """The run's calibrated site with each camera's video as its source."""
    document = yaml.safe_load((run / "site.yaml").read_text())
    for camera in document["cameras"]:
        camera["source"] = str(run / "cameras" / f"{camera['id']}.mp4")
    path = tmp_path / "site.yaml"
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    return path


@pytest.fixture
def store(tmp_path: Path) -> Iterator[EventStore]:
    url = f"sqlite:///{tmp_path}/events.db"
    upgrade(url)
    with open_store(url) as opened:
        yield opened


@pytest.fixture
def backend(store: EventStore, site: Site, tmp_path: Path) -> Iterator[tuple[LiveBackend, str]]:
    with serving_with_token(store, site, f"sqlite:///{tmp_path}/events.db") as served:
        yield served


def start_ingest(
    site_file: Path,
    backend: LiveBackend,
    secret: str,
    activity_model: Path,
    spool: Path,
    log: Path,
    *extra: str,
) -> subprocess.Popen[bytes]:
    env = dict(os.environ, FORGETRACE_INGEST_TOKEN=secret)
    env.pop("FORGETRACE_BROKER_URL", None)
    command = [*FORGETRACE, "ingest", "--site", str(site_file), "--backend", backend.url]
    command += ["--spool", str(spool), "--pose-model", str(POSE_MODEL)]
    command += ["--activity-model", str(activity_model), "--batch-size", "10"]
    command += ["--flush-interval", "0.2", *extra]
    with log.open("w") as out:  # the child keeps its own copy of the descriptor
        return subprocess.Popen(command, cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT)


def stored_positions(store: EventStore, site: Site) -> list[tuple[str, str, float, float, float]]:
    return position_rows(p for crane in site.crane_ids for p in store.read_positions(crane))


def spooled(spool: Path) -> list[Path]:
    return sorted(spool.glob("*.json"))


def test_the_backend_stopped_mid_run_loses_and_doubles_nothing(
    site_file: Path,
    site: Site,
    store: EventStore,
    backend: tuple[LiveBackend, str],
    activity_model: Path,
    uninterrupted: CollectingSink,
    tmp_path: Path,
) -> None:
    live, secret = backend
    spool, log = tmp_path / "spool", tmp_path / "ingest.log"
    ingest = start_ingest(
        site_file, live, secret, activity_model, spool, log, "--pace", "fast", "--until-end"
    )
    try:
        wait_until(lambda: len(stored_positions(store, site)) >= 10, "first telemetry", 60)
        live.stop()
        wait_until(
            lambda: len(spooled(spool)) >= 2 or ingest.poll() is not None,
            "batches spooled while the backend is down",
            60,
        )
        assert spooled(spool), log.read_text()
        live.start()
        assert ingest.wait(timeout=120) == 0, log.read_text()
    finally:
        if ingest.poll() is None:
            ingest.kill()
            ingest.wait()

    expected_facts = fact_rows(f for f, _ in uninterrupted.facts)
    assert expected_facts, "the pipeline produced no facts to compare"
    assert fact_rows(store.read()) == expected_facts
    evidence = evidence_beside(store)
    for fact, decision in uninterrupted.facts:  # each fact's keyframes came through the spool
        stored = [(k.camera, k.kind) for k in evidence.entries(fact.event_id)]
        assert stored == [(i.camera, i.kind) for i in decision.evidence]
        assert {camera for camera, _ in stored} == set(decision.cameras)
    assert stored_positions(store, site) == position_rows(uninterrupted.telemetry)
    assert not spooled(spool)
    assert not list((spool / "rejected").iterdir())
    text = log.read_text()
    assert "backend unreachable" in text
    assert "camera c1" in text  # health is logged


def test_sigterm_stops_ingest_cleanly_with_everything_delivered(
    site_file: Path,
    site: Site,
    store: EventStore,
    backend: tuple[LiveBackend, str],
    activity_model: Path,
    uninterrupted: CollectingSink,
    tmp_path: Path,
) -> None:
    live, secret = backend
    spool, log = tmp_path / "spool", tmp_path / "ingest.log"
    health = tmp_path / "health.json"
    ingest = start_ingest(
        site_file, live, secret, activity_model, spool, log, "--health-file", str(health)
    )
    try:
        wait_until(lambda: len(stored_positions(store, site)) >= 4, "telemetry at real pace", 60)
        assert live.app is not None
        board = live.app.state.cameras
        wait_until(
            lambda: all(s.state == "live" and s.frame_time for s in board.statuses()),
            "every camera reported live, with a frame",
            30,
        )
        ingest.send_signal(signal.SIGTERM)
        assert ingest.wait(timeout=30) == 0, log.read_text()
    finally:
        if ingest.poll() is None:
            ingest.kill()
            ingest.wait()

    stored = stored_positions(store, site)
    assert len(stored) < len(uninterrupted.telemetry)  # stopped before the end
    assert set(stored) <= set(position_rows(uninterrupted.telemetry))
    assert set(map(str, fact_rows(store.read()))) <= set(
        map(str, fact_rows(f for f, _ in uninterrupted.facts))
    )
    assert not spooled(spool)
    text = log.read_text()
    assert "signal SIGTERM: stopping" in text
    assert "stopped" in text
    assert health.is_file()
    assert set(yaml.safe_load(health.read_text())["cameras"]) == {"c1", "c2", "c3"}
    for camera in site.cameras:
        frame = board.frame(camera.id)
        image = cv2.imdecode(np.frombuffer(frame.jpeg, np.uint8), cv2.IMREAD_COLOR)
        assert image is not None, f"{camera.id}: not a JPEG"
        assert image.shape == (camera.frame_height_px, camera.frame_width_px, 3)


def test_a_missing_model_is_named_before_any_camera_or_the_backend_is_touched(
    site_file: Path, activity_model: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from backend.cli.main import main

    token = tmp_path / "token"
    token.write_text("not-needed-yet")
    argv = ["ingest", "--site", str(site_file), "--token-file", str(token)]
    argv += ["--backend", "http://127.0.0.1:9", "--spool", str(tmp_path / "spool")]
    argv += ["--pose-model", str(POSE_MODEL), "--activity-model", str(activity_model)]
    missing = tmp_path / "carry.onnx"
    assert main([*argv, "--carry-model", str(missing)]) == 2
    assert f"{missing}: no such carry model" in capsys.readouterr().err
    assert not (tmp_path / "spool").exists()
