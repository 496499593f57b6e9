"""`forgetrace ingest` reading a site's three cameras live from a real RTSP server on loopback.

The server is GStreamer's (``tests/support/rtsp_server.py``, under the system interpreter), one
process with one mount per camera, serving the videos of the twin run that holds crane-1's
first grasp (``demo_run_with_a_grasp``) looped. The videos are cut (stream copy, at a keyframe)
to start ``CUT_S`` seconds in, shortly before that grasp's stationary interval, so a fact
arrives within a minute of streaming. The site file names
``rtsp://viewer:PASSWORD@127.0.0.1:PORT/cN`` as the cameras' sources; ingest runs embedded in
live mode against the real API (uvicorn in a thread, SQLite) with an ingest token, and writes
its cameras' health to ``--health-file``.

- Telemetry and ``ActivityObserved`` facts arrive in the store.
- The server is killed (SIGKILL) mid-stream: the health file shows every camera offline, and
  ingest keeps running.
- The server comes back on the same port: every camera reconnects (live again, reconnects
  counted) and telemetry resumes, with positions timed after the restart.
- SIGTERM: exit 0, nothing left in the spool; the password appears in no log or health line.

The stream's timeline is the wall clock. Nothing here depends on the classifier's accuracy (a
grasping model labels every stop it is given); the shipped pose model need only place crane-1
at the grasp's stop, which all three cameras show. Every wait is a poll with a deadline. A
missing system piece fails the test, naming it.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
import yaml

from backend.domain.events import ActivityObserved, CranePosition
from backend.domain.site import Site
from backend.sites import load_site
from backend.store import EventStore, open_store
from backend.store.migrate import upgrade
from tests.support.live_backend import LiveBackend, serving_with_token, wait_until

ROOT = Path(__file__).resolve().parents[2]
POSE_MODEL = ROOT / "models" / "pose.onnx"
FORGETRACE = [sys.executable, "-m", "backend.cli.main"]
SYSTEM_PYTHON = Path("/usr/bin/python3")
SERVER = ROOT / "tests" / "support" / "rtsp_server.py"
INSTALL = (
    "run scripts/ensure-system-packages.sh (as root), or apt-get install python3-gi "
    "gir1.2-gst-rtsp-server-1.0 gstreamer1.0-plugins-good gstreamer1.0-plugins-bad "
    "gstreamer1.0-plugins-ugly gstreamer1.0-libav ffmpeg"
)
CAMERAS = ("c1", "c2", "c3")
CUT_S = 110
"""Where the served videos start in the 240 s run: crane-1 comes to a stop over WP1 at about
122 s, takes it up at 152 s and moves off at about 166 s, closing its proposal
(``tests.support.twin_runs``; the run keys a frame every 10 s). All three cameras see that stop,
so its proposal does not hang on how one far view's fixes jitter: the 90 s run's stop that this
test used before was a crane parked 62 m from c1, which c1 alone saw, and a better pose model
kept seeing it there as it drove off."""
FACT_WITHIN_S = 90
"""The stop closes about 58 s into the stream (two fixes of median lag included)."""
SECRET = "s3cret-pw"
OFFLINE = {"down", "connecting"}
STALE_MARGIN = timedelta(seconds=1.5)
"""A frame counts for one period (1 s) after it was grabbed; a half second for scheduling."""


class MultiMountServer:
    """The support server serving one video per camera on one port, as a child process."""

    def __init__(self, videos: dict[str, Path], log: Path) -> None:
        self.videos, self.log = videos, log
        self.process: subprocess.Popen[str] | None = None
        self.port = 0

    def start(self, port: int = 0) -> dict[str, str]:
        """Start (on ``port``; 0: a free one); the URL of every camera."""
        command = [str(SYSTEM_PYTHON), str(SERVER), "--port", str(port)]
        for camera, video in self.videos.items():
            command += ["--mount", f"/{camera}={video}"]
        with self.log.open("a") as errors:
            self.process = subprocess.Popen(
                command, stdout=subprocess.PIPE, stderr=errors, text=True
            )
        assert self.process.stdout is not None
        line = self.process.stdout.readline()  # printed, or the server exits, within ~1 s
        if not line.startswith("READY "):
            self.kill()
            why = self.log.read_text().strip() or "no message"
            pytest.fail(f"the RTSP test server did not start ({why}): {INSTALL}", pytrace=False)
        urls = line.split()[1:]
        self.port = int(urls[0].rsplit(":", 1)[1].split("/")[0])
        return dict(zip(self.videos, urls, strict=True))

    def kill(self) -> None:
        """SIGKILL: the server dies mid-stream, its connections cut."""
        if self.process is None:
            return
        if self.process.poll() is None:
            self.process.kill()
        self.process.wait()
        if self.process.stdout is not None:
            self.process.stdout.close()
        self.process = None


@pytest.fixture(scope="module")
def served_videos(
    demo_run_with_a_grasp: Path, tmp_path_factory: pytest.TempPathFactory
) -> dict[str, Path]:
    """Each camera's video from ``CUT_S`` on, the H.264 stream copied (no re-encoding)."""
    ffmpeg = shutil.which("ffmpeg")
    missing = [str(p) for p in (SYSTEM_PYTHON,) if not p.exists()]
    if ffmpeg is None:
        missing.append("ffmpeg")
    if missing:
        pytest.fail(f"missing for the RTSP tests: {', '.join(missing)}: {INSTALL}", pytrace=False)
    assert ffmpeg is not None
    folder = tmp_path_factory.mktemp("served")
    videos = {}
    for camera in CAMERAS:
        videos[camera] = folder / f"{camera}.mp4"
        source = demo_run_with_a_grasp / "cameras" / f"{camera}.mp4"
        subprocess.run(
            [ffmpeg, "-hide_banner", "-loglevel", "error", "-y", "-ss", str(CUT_S),
             "-i", str(source), "-c", "copy", str(videos[camera])],
            check=True,
        )  # fmt: skip
    return videos


@pytest.fixture
def server(served_videos: dict[str, Path], tmp_path: Path) -> Iterator[MultiMountServer]:
    running = MultiMountServer(served_videos, tmp_path / "rtsp_server.log")
    yield running
    running.kill()


@pytest.fixture
def site(demo_run_with_a_grasp: Path) -> Site:
    return load_site(demo_run_with_a_grasp / "site.yaml")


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


def rtsp_site_file(run: Path, urls: dict[str, str], path: Path) -> Path:
    """The run's calibrated site, gates and heights as generated, with each camera's stream
    (with credentials) as its source. (The grasping model labels every stop it is given; the
    grasp's stop comes down to the workpiece, so the handling gate lets it through.)"""
    document = yaml.safe_load((run / "site.yaml").read_text())
    for camera in document["cameras"]:
        camera["source"] = urls[camera["id"]].replace("rtsp://", f"rtsp://viewer:{SECRET}@", 1)
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    return path


def cameras_health(path: Path) -> dict[str, Any]:
    """The health file's cameras by id; empty before it is first written."""
    try:
        cameras: dict[str, Any] = json.loads(path.read_text())["cameras"]
    except FileNotFoundError:
        return {}
    return cameras


def all_cameras(path: Path, states: set[str], reconnects: int = 0) -> bool:
    health = cameras_health(path)
    return set(health) == set(CAMERAS) and all(
        h["state"] in states and h["reconnects"] >= reconnects for h in health.values()
    )


def positions(store: EventStore, site: Site) -> list[CranePosition]:
    return [p for crane in site.crane_ids for p in store.read_positions(crane)]


def facts(store: EventStore) -> list[ActivityObserved]:
    return [f for f in store.read() if isinstance(f, ActivityObserved)]


def test_live_rtsp_ingest_survives_the_server_dying_and_coming_back(
    server: MultiMountServer,
    demo_run_with_a_grasp: Path,
    site: Site,
    store: EventStore,
    backend: tuple[LiveBackend, str],
    grasping_model: Path,
    tmp_path: Path,
) -> None:
    live, secret = backend
    site_file = rtsp_site_file(demo_run_with_a_grasp, server.start(), tmp_path / "site.yaml")
    spool, log, health = tmp_path / "spool", tmp_path / "ingest.log", tmp_path / "health.json"
    env = dict(os.environ, FORGETRACE_INGEST_TOKEN=secret)
    env.pop("FORGETRACE_BROKER_URL", None)
    command = [*FORGETRACE, "ingest", "--site", str(site_file), "--backend", live.url]
    command += ["--spool", str(spool), "--pose-model", str(POSE_MODEL)]
    command += ["--activity-model", str(grasping_model), "--health-file", str(health)]
    command += ["--batch-size", "10", "--flush-interval", "0.2", "--health-every", "5"]
    with log.open("w") as out:
        ingest = subprocess.Popen(command, cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT)

    def running() -> bool:
        if ingest.poll() is not None:
            raise AssertionError(f"ingest exited {ingest.returncode}:\n{log.read_text()}")
        return True

    try:
        wait_until(lambda: running() and all_cameras(health, {"live"}), "every camera live", 30)
        wait_until(lambda: running() and len(positions(store, site)) >= 5, "telemetry", 20)
        wait_until(
            lambda: running() and bool(facts(store)), "an ActivityObserved fact", FACT_WITHIN_S
        )

        server.kill()
        killed_at = datetime.now(UTC)
        wait_until(lambda: running() and all_cameras(health, OFFLINE), "every camera offline", 15)
        offline = cameras_health(health)
        assert all(h["last_error"] for h in offline.values()), offline
        assert ingest.poll() is None

        server.start(port=server.port)
        restarted_at = datetime.now(UTC)
        wait_until(
            lambda: running() and all_cameras(health, {"live"}, reconnects=1),
            "every camera live again after the restart",
            30,
        )
        wait_until(
            lambda: running() and any(p.time > restarted_at for p in positions(store, site)),
            "telemetry after the restart",
            20,
        )
        back = cameras_health(health)
        assert all(
            datetime.fromisoformat(h["last_frame_time"]) > restarted_at for h in back.values()
        ), back

        ingest.send_signal(signal.SIGTERM)
        assert ingest.wait(timeout=30) == 0, log.read_text()
    finally:
        if ingest.poll() is None:
            ingest.kill()
            ingest.wait()

    # While the server was away no camera saw a crane: at most a frame grabbed just before the
    # kill is used, within its one-period staleness limit, and then only predictions.
    seen = [p for p in positions(store, site) if p.quality != "predicted"]
    assert not [p for p in seen if killed_at + STALE_MARGIN < p.time < restarted_at]
    assert not list(spool.glob("*.json"))
    rejected = spool / "rejected"
    assert not rejected.exists() or not list(rejected.iterdir())
    text = log.read_text()
    assert "signal SIGTERM: stopping" in text
    for camera in CAMERAS:
        assert f"camera {camera} (rtsp://*:*@127.0.0.1:{server.port}/{camera}): live -> " in text
    assert SECRET not in text
    assert SECRET not in health.read_text()
