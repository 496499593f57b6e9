"""``RtspSource`` against a real RTSP server on 127.0.0.1: live frames, a drop, a comeback.

The server is GStreamer's, run by ``tests/support/rtsp_server.py`` under the system interpreter
(``/usr/bin/python3``, where PyGObject lives), serving a small H.264 MP4 made here with ffmpeg,
looped. A missing system piece fails the test, naming it: ``scripts/ensure-system-packages.sh``
installs them. Every wait is a poll with a deadline, never a fixed sleep.
"""

from __future__ import annotations

import re
import shutil
import signal
import socket
import subprocess
import time
from collections.abc import Callable, Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import TypeVar

import numpy as np
import pytest

from workers.rtsp import RtspSettings, RtspSource, open_rtsp
from workers.sources import CameraHealth, CameraState, StreamOpenError
from workers.synchroniser import Synchroniser, WallClock

SYSTEM_PYTHON = Path("/usr/bin/python3")
SERVER = Path(__file__).resolve().parents[1] / "support" / "rtsp_server.py"
PACKAGES = (
    "python3-gi gir1.2-gst-rtsp-server-1.0 gstreamer1.0-plugins-good gstreamer1.0-plugins-bad "
    "gstreamer1.0-plugins-ugly gstreamer1.0-libav ffmpeg"
)
INSTALL = f"run scripts/ensure-system-packages.sh (as root) or apt-get install {PACKAGES}"
SECRET = "s3cret-pw"
SETTINGS = RtspSettings(
    open_timeout_s=4.0,
    read_timeout_s=1.5,
    backoff_initial_s=0.2,
    backoff_max_s=0.8,
    stale_after_s=0.5,
    retrieve_every_s=0.05,
)
T = TypeVar("T")


def wait_for(what: str, probe: Callable[[], T | None], timeout_s: float) -> T:
    """Poll ``probe`` until it returns something truthy; fail naming ``what`` at the deadline."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = probe()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"waited {timeout_s} s for {what}; last: {value!r}")
        time.sleep(0.05)


def health_where(
    source: RtspSource, ok: Callable[[CameraHealth], bool]
) -> Callable[[], CameraHealth | None]:
    """A probe for ``wait_for``: the source's health once ``ok`` holds for it."""

    def probe() -> CameraHealth | None:
        health = source.health()
        return health if ok(health) else None

    return probe


def in_state(state: CameraState, frames_over: int = 0) -> Callable[[CameraHealth], bool]:
    return lambda h: h.state is state and h.frames_received > frames_over


class RtspServer:
    """The support server as a child process; ``start`` waits for its ``READY <url>`` line."""

    def __init__(self, video: Path, log: Path) -> None:
        self.video, self.log = video, log
        self.process: subprocess.Popen[str] | None = None
        self.url = ""

    def start(self, port: int = 0) -> str:
        command = [str(SYSTEM_PYTHON), str(SERVER), str(self.video), "--port", str(port)]
        with self.log.open("w") as errors:
            self.process = subprocess.Popen(
                command, stdout=subprocess.PIPE, stderr=errors, text=True
            )
        assert self.process.stdout is not None
        line = self.process.stdout.readline()  # the server prints it, or exits, within ~1 s
        if not line.startswith("READY "):
            self.stop()
            why = self.log.read_text().strip() or "no message"
            pytest.fail(f"the RTSP test server did not start ({why}): {INSTALL}", pytrace=False)
        self.url = line.split()[1]
        return self.url

    @property
    def port(self) -> int:
        return int(self.url.rsplit(":", 1)[1].split("/")[0])

    def freeze(self, frozen: bool = True) -> None:
        """Stop the server in its tracks (SIGSTOP): the connection stays open, frames stop."""
        assert self.process is not None
        self.process.send_signal(signal.SIGSTOP if frozen else signal.SIGCONT)

    def stop(self) -> None:
        if self.process is None:
            return
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        if self.process.stdout is not None:
            self.process.stdout.close()
        self.process = None


def missing_system_pieces() -> list[str]:
    """What the RTSP tests need from the system and do not find."""
    missing = [str(p) for p in (SYSTEM_PYTHON, SERVER) if not p.exists()]
    if shutil.which("ffmpeg") is None:
        missing.append("ffmpeg")
    if SYSTEM_PYTHON.exists():
        probe = subprocess.run(
            [str(SYSTEM_PYTHON), "-c", "import gi; gi.require_version('GstRtspServer', '1.0')"],
            capture_output=True,
            text=True,
            check=False,
        )
        if probe.returncode != 0:
            why = (probe.stderr.strip().splitlines() or ["no message"])[-1]
            missing.append(f"PyGObject with GstRtspServer for {SYSTEM_PYTHON} ({why})")
    return missing


@pytest.fixture(scope="module")
def clip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two seconds of H.264 at 25 FPS, a keyframe every 5 frames (quick to open, to loop)."""
    missing = missing_system_pieces()
    if missing:
        pytest.fail(f"missing for the RTSP tests: {', '.join(missing)}: {INSTALL}", pytrace=False)
    ffmpeg = shutil.which("ffmpeg")
    assert ffmpeg is not None
    video = tmp_path_factory.mktemp("rtsp") / "cam1.mp4"
    subprocess.run(
        [
            ffmpeg, "-hide_banner", "-loglevel", "error", "-y", "-f", "lavfi",
            "-i", "testsrc=size=320x240:rate=25", "-t", "2", "-c:v", "libx264",
            "-preset", "ultrafast", "-pix_fmt", "yuv420p", "-g", "5", "-bf", "0", str(video),
        ],
        check=True,
    )  # fmt: skip
    return video


@pytest.fixture
def server(clip: Path, tmp_path: Path) -> Iterator[RtspServer]:
    running = RtspServer(clip, tmp_path / "rtsp_server.log")
    yield running
    running.stop()


def with_credentials(url: str) -> str:
    return url.replace("rtsp://", f"rtsp://viewer:{SECRET}@", 1)


def test_a_stream_is_read_live_survives_a_server_restart_and_never_shows_its_password(
    server: RtspServer,
) -> None:
    url = with_credentials(server.start())
    with RtspSource("cam1", url, SETTINGS) as source:
        live = wait_for("live frames", health_where(source, in_state(CameraState.LIVE, 10)), 10.0)
        assert live.source == f"rtsp://*:*@127.0.0.1:{server.port}/cam1"
        assert live.last_frame_time is not None
        assert live.reconnects == 0
        assert live.fps > 5
        frame = source.latest(datetime.now(UTC))
        assert frame is not None
        assert frame.image.shape == (240, 320, 3)
        assert frame.image.dtype == np.uint8
        assert (datetime.now(UTC) - frame.time).total_seconds() < 0.5  # the newest, not buffered

        sync = Synchroniser([source], WallClock(), period_s=0.2)
        instants = []
        for instant in sync:
            instants.append(instant)
            if len(instants) == 3:
                break
        assert [sorted(i.frames) for i in instants] == [["cam1"]] * 3
        assert all(i.frames["cam1"].shape == (240, 320, 3) for i in instants)
        assert instants[1].time > instants[0].time

        server.freeze()  # a camera that hangs: open, silent
        stale = wait_for(
            "the stream to go stale", health_where(source, in_state(CameraState.STALE)), 3.0
        )
        assert stale.fps == 0
        assert "cam1" not in sync.instant(datetime.now(UTC)).frames  # its frame is old: left out
        timed_out = wait_for(
            "the read timeout", health_where(source, in_state(CameraState.DOWN)), 5.0
        )
        assert re.search(r"no frame for 1\.\d s \(read timeout\)", timed_out.last_error or "")
        server.freeze(False)
        resumed = wait_for(
            "frames after the hang",
            health_where(source, in_state(CameraState.LIVE, timed_out.frames_received + 10)),
            10.0,
        )
        assert resumed.reconnects >= 1

        server.stop()
        down = wait_for("the drop to show", health_where(source, in_state(CameraState.DOWN)), 5.0)
        assert down.last_error is not None
        assert "ended" in down.last_error or "no frame" in down.last_error
        backing_off = wait_for(
            "a failed reconnect, waiting longer",
            health_where(source, lambda h: h.backoff_s >= 0.4),
            5.0,
        )
        assert "Connection refused" in (backing_off.last_error or "")
        assert backing_off.reconnects >= 2  # the drop waited 0.2 s, the refused retry 0.4 s
        assert backing_off.fps == 0
        assert source.health().state in (CameraState.DOWN, CameraState.CONNECTING)
        dropped_at = datetime.now(UTC)
        assert "cam1" not in sync.instant(dropped_at).frames  # its frame is stale: left out
        counted = source.health().frames_received

        server.start(port=server.port)
        back = wait_for(
            "frames after the restart",
            health_where(source, in_state(CameraState.LIVE, counted + 10)),
            10.0,
        )
        assert back.reconnects >= 3
        again = source.latest(datetime.now(UTC))
        assert again is not None
        assert again.time > dropped_at
        for health in (live, stale, timed_out, resumed, down, backing_off, back):
            assert SECRET not in repr(health)
    assert source.finished
    assert source.health().state is CameraState.DOWN


def test_a_silent_server_fails_the_open_within_its_timeout_naming_it_without_the_password() -> None:
    with socket.socket() as silent:  # accepts connections (the backlog) and never answers
        silent.bind(("127.0.0.1", 0))
        silent.listen(4)
        url = f"rtsp://viewer:{SECRET}@127.0.0.1:{silent.getsockname()[1]}/cam1"
        began = time.monotonic()
        with pytest.raises(
            StreamOpenError, match="no stream within the 1 s open timeout"
        ) as caught:
            open_rtsp(url, RtspSettings(open_timeout_s=1.0))
        took = time.monotonic() - began
    assert 0.8 <= took < 3.0
    assert SECRET not in str(caught.value)
    assert "rtsp://*:*@127.0.0.1" in str(caught.value)


def test_an_unreachable_camera_is_down_with_a_clear_error_and_keeps_retrying() -> None:
    with socket.socket() as probe:  # a port free a moment ago: nobody listens there
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    with RtspSource("cam9", f"rtsp://viewer:{SECRET}@127.0.0.1:{port}/cam9", SETTINGS) as source:
        health = wait_for(
            "two failed reconnects", health_where(source, lambda h: h.reconnects >= 2), 5.0
        )
        assert health.frames_received == 0
        assert health.last_frame_time is None
        assert source.latest(datetime.now(UTC)) is None
        assert health.last_error == (
            f"rtsp://*:*@127.0.0.1:{port}/cam9: cannot connect to 127.0.0.1:{port}: "
            "Connection refused"
        )
