"""Video sources from files, and the synchroniser that turns them into instants (issue 5).

Real files throughout: H.264 MP4s written by the twin's own ``sim.video.VideoWriter`` (with its
frame log), PNG folders written by OpenCV. Each frame is painted with its index, so a test can
tell which frame a source handed out, and with a pure red corner, so it can tell RGB from BGR.
"""

from __future__ import annotations

import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray
from pydantic import SecretStr

from backend.domain.site import Camera
from sim.effects import FrameStatus
from sim.video import VideoWriter
from workers.file_sources import FrameLog, ImageFolderSource, VideoFileSource, read_frame_log
from workers.rtsp import RtspSettings, RtspSource, check_rtsp_url, open_rtsp
from workers.site_sources import source_for_camera
from workers.sources import (
    CameraState,
    EmptySourceError,
    SourceError,
    SourceNotFoundError,
    StreamOpenError,
    UnreadableSourceError,
    UnsupportedSourceError,
    redact_url,
)
from workers.synchroniser import ReplayClock, Synchroniser

T0 = datetime(2024, 10, 1, 6, 0, 0, tzinfo=UTC)
W, H = 64, 48


def painted(index: int) -> NDArray[np.uint8]:
    """A BGR frame whose grey level says its index, with a pure red top-left corner."""
    image = np.full((H, W, 3), 10 + 10 * index, dtype=np.uint8)
    image[:16, :16] = (0, 0, 255)
    return image


def index_of(rgb: NDArray[np.uint8]) -> int:
    """The index a (decoded, RGB) frame was painted with."""
    return round((float(rgb[H // 2 :, W // 2 :].mean()) - 10) / 10)


def write_video(
    path: Path, count: int, fps: float = 1.0, statuses: dict[int, FrameStatus] | None = None
) -> Path:
    with VideoWriter(path, W, H, fps) as writer:
        for i in range(count):
            status = (statuses or {}).get(i, "ok")
            image = np.zeros((H, W, 3), np.uint8) if status == "dropped" else painted(i)
            writer.write(image, T0 + timedelta(seconds=i / fps), status)
    return path


def write_folder(folder: Path, count: int) -> Path:
    folder.mkdir()
    for i in range(count):
        assert cv2.imwrite(str(folder / f"img_{i:03d}.png"), painted(i))
    (folder / "notes.txt").write_text("not an image")
    return folder


def camera(source: str | None, fps: float = 1.0) -> Camera:
    return Camera(
        id="c1",
        role="longitudinal",
        source=None if source is None else SecretStr(source),
        frame_width_px=W,
        frame_height_px=H,
        fps=fps,
        homography=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
        vertical_displacement=(0.0, 0.0),
    )


# --- files ---------------------------------------------------------------------------------------


def test_a_video_is_read_in_order_as_rgb_timed_from_start_and_fps(tmp_path: Path) -> None:
    video = write_video(tmp_path / "c1.mp4", 5, fps=2.0)
    start = datetime(2025, 1, 1, tzinfo=UTC)
    with VideoFileSource("c1", video, start=start) as source:
        frames = list(source.frames())
        assert source.finished
        assert source.health().state is CameraState.DOWN
        assert "ended after 5 frames" in (source.health().last_error or "")
    assert [f.index for f in frames] == [0, 1, 2, 3, 4]
    assert [f.time for f in frames] == [start + timedelta(seconds=i / 2) for i in range(5)]
    assert [index_of(f.image) for f in frames] == [0, 1, 2, 3, 4]
    first = frames[0].image
    assert first.shape == (H, W, 3)
    assert first.dtype == np.uint8
    red = first[4:12, 4:12].reshape(-1, 3).mean(axis=0)
    assert red[0] > 200 > 60 > max(red[1], red[2])  # R high, G and B low: RGB, not BGR


def test_a_given_fps_overrides_the_containers(tmp_path: Path) -> None:
    video = write_video(tmp_path / "c1.mp4", 3, fps=1.0)
    with VideoFileSource("c1", video, start=T0, fps=10.0) as source:
        assert [f.time for f in source.frames()][-1] == T0 + timedelta(seconds=0.2)


def test_a_twin_video_is_timed_by_its_frame_log_and_its_dropped_frames_are_no_frames(
    tmp_path: Path,
) -> None:
    video = write_video(tmp_path / "c2.mp4", 5, statuses={2: "dropped", 3: "frozen"})
    log = read_frame_log(tmp_path / "c2.frames.jsonl")
    assert log.times == tuple(T0 + timedelta(seconds=i) for i in range(5))
    assert log.dropped == {2}
    with VideoFileSource.from_twin("c2", video) as source:
        frames = list(source.frames())
    assert [f.index for f in frames] == [0, 1, 3, 4]
    assert [f.time for f in frames] == [T0 + timedelta(seconds=i) for i in (0, 1, 3, 4)]
    assert [index_of(f.image) for f in frames] == [0, 1, 3, 4]


def test_latest_hands_out_the_newest_frame_at_or_before_the_time_and_never_one_ahead(
    tmp_path: Path,
) -> None:
    video = write_video(tmp_path / "c1.mp4", 10, fps=4.0)
    with VideoFileSource("c1", video, start=T0) as source:
        assert source.latest(T0 - timedelta(seconds=1)) is None
        first = source.latest(T0 + timedelta(seconds=0.1))
        assert first is not None
        assert first.index == 0
        skipped = source.latest(T0 + timedelta(seconds=1.3))  # frames 1-4 grabbed, 5 not yet due
        assert skipped is not None
        assert (skipped.index, index_of(skipped.image)) == (5, 5)
        assert source.latest(T0 + timedelta(seconds=1.3)) is skipped
        assert not source.finished
        last = source.latest(T0 + timedelta(hours=1))
        assert last is not None
        assert last.index == 9
        assert source.finished


def test_an_image_folder_is_read_in_sorted_name_order_ignoring_other_files(tmp_path: Path) -> None:
    folder = write_folder(tmp_path / "c3", 4)
    source = ImageFolderSource("c3", folder, start=T0, fps=0.5)
    frames = list(source.frames())
    assert [f.time for f in frames] == [T0 + timedelta(seconds=2 * i) for i in range(4)]
    assert [index_of(f.image) for f in frames] == [0, 1, 2, 3]
    assert tuple(frames[0].image[0, 0]) == (255, 0, 0)  # PNG is lossless: exactly RGB red
    assert source.finished


def test_reading_at_real_pace_takes_the_files_duration(tmp_path: Path) -> None:
    folder = write_folder(tmp_path / "c3", 3)
    source = ImageFolderSource("c3", folder, start=T0, fps=10.0)
    began = time.monotonic()
    assert len(list(source.frames(realtime=True))) == 3
    assert time.monotonic() - began >= 0.19  # frames at 0, 0.1 and 0.2 s


@pytest.mark.parametrize(
    ("build", "error", "words"),
    [
        (lambda d: VideoFileSource("c1", d / "nope.mp4", start=T0), SourceNotFoundError,
         "no such video file"),
        (lambda d: VideoFileSource("c1", d, start=T0), SourceNotFoundError, "is a folder"),
        (lambda d: ImageFolderSource("c1", d / "nope", start=T0, fps=1), SourceNotFoundError,
         "no such folder"),
        (lambda d: ImageFolderSource("c1", d / "empty", start=T0, fps=1), EmptySourceError,
         "no image files"),
        (lambda d: VideoFileSource("c1", d / "bad.mp4", start=T0), UnreadableSourceError,
         "cannot open the video"),
        (lambda d: list(ImageFolderSource("c1", d / "broken", start=T0, fps=1).frames()),
         UnreadableSourceError, "not a readable image"),
        (lambda d: VideoFileSource.from_twin("c1", d / "bad.mp4"), SourceNotFoundError,
         "no such frame log"),
    ],
)  # fmt: skip
def test_file_errors_name_the_camera_the_path_and_the_problem(
    tmp_path: Path, build: object, error: type[Exception], words: str
) -> None:
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "readme.txt").write_text("no images here")
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "a.png").write_bytes(b"not a png")
    (tmp_path / "bad.mp4").write_bytes(b"not a video at all")
    assert callable(build)
    with pytest.raises(error, match=words) as caught:
        build(tmp_path)
    assert str(tmp_path) in str(caught.value)
    assert "c1" in str(caught.value)


def test_a_malformed_frame_log_names_its_line(tmp_path: Path) -> None:
    path = tmp_path / "c1.frames.jsonl"
    path.write_text('{"frame": 0, "time": "2024-10-01T06:00:00.000Z"}\n{"frame": 1}\n')
    with pytest.raises(UnreadableSourceError, match=r"c1\.frames\.jsonl:2: bad frame record"):
        read_frame_log(path)


def test_frame_log_times_must_not_decrease() -> None:
    with pytest.raises(ValueError, match="must not decrease"):
        FrameLog((T0, T0 - timedelta(seconds=1)))


# --- site cameras and URLs -----------------------------------------------------------------------


def test_a_site_cameras_source_picks_folder_video_or_stream(tmp_path: Path) -> None:
    folder = write_folder(tmp_path / "imgs", 2)
    video = write_video(tmp_path / "c1.mp4", 2)
    as_folder = source_for_camera(camera(str(folder), fps=2.0), start=T0)
    assert isinstance(as_folder, ImageFolderSource)
    assert as_folder.timeline.time(1) == T0 + timedelta(seconds=0.5)
    as_twin = source_for_camera(camera(f"file://{video}"))
    assert isinstance(as_twin, VideoFileSource)
    assert as_twin.first_time == T0
    as_twin.close()
    stream = source_for_camera(camera("rtsp://admin:hunter2@10.0.0.5/stream1"))
    assert isinstance(stream, RtspSource)
    assert stream.health().source == "rtsp://*:*@10.0.0.5/stream1"
    assert stream.health().state is CameraState.CONNECTING
    assert not stream.finished


def test_a_camera_source_with_another_scheme_is_refused_without_its_credentials() -> None:
    with pytest.raises(UnsupportedSourceError, match="unsupported scheme 'http'") as caught:
        source_for_camera(camera("http://admin:hunter2@10.0.0.5/video.mjpg"))
    assert "hunter2" not in str(caught.value)
    assert "c1" in str(caught.value)
    with pytest.raises(SourceError, match="c1: no source"):
        source_for_camera(camera(None))


@pytest.mark.parametrize(
    ("text", "shown"),
    [
        ("rtsp://admin:hunter2@10.0.0.5:554/s1", "rtsp://*:*@10.0.0.5:554/s1"),
        ("rtsp://admin@10.0.0.5/s1", "rtsp://*:*@10.0.0.5/s1"),
        ("rtsps://u:p%40ss@cam/x?y=1", "rtsps://*:*@cam/x?y=1"),
        ("rtsp://u:p@ss@cam/x", "rtsp://*:*@cam/x"),
        ("cannot open rtsp://a:b@h1/x and rtsp://c:d@h2/y", "cannot open rtsp://*:*@h1/x and "
         "rtsp://*:*@h2/y"),
        ("rtsp://10.0.0.5/s1", "rtsp://10.0.0.5/s1"),
        ("/videos/c1.mp4", "/videos/c1.mp4"),
        ("", ""),
    ],
)  # fmt: skip
def test_redaction_hides_the_user_and_password_of_every_url(text: str, shown: str) -> None:
    assert redact_url(text) == shown


@pytest.mark.parametrize(
    ("url", "words"),
    [
        ("http://u:secret@cam/stream", "unsupported scheme 'http'"),
        ("/videos/c1.mp4", "unsupported scheme '\\(none\\)'"),
        ("rtsp://u:secret@/stream", "no host"),
        ("rtsp://u:secret@cam:99999/stream", "not a valid URL"),
    ],
)
def test_a_bad_stream_url_is_refused_up_front_naming_the_problem(url: str, words: str) -> None:
    with pytest.raises(UnsupportedSourceError, match=words) as caught:
        RtspSource("c1", url)
    assert "secret" not in str(caught.value)


def test_rtsp_default_ports() -> None:
    assert check_rtsp_url("rtsp://cam/x") == ("cam", 554)
    assert check_rtsp_url("RTSPS://cam/x") == ("cam", 322)
    assert check_rtsp_url("rtsp://u:p@cam:8554/x") == ("cam", 8554)


def test_a_refused_connection_is_reported_at_once_without_credentials() -> None:
    import socket

    with socket.socket() as probe:  # a port that was free a moment ago: nobody listens there
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    began = time.monotonic()
    with pytest.raises(StreamOpenError, match="Connection refused") as caught:
        open_rtsp(f"rtsp://u:secret@127.0.0.1:{port}/cam1", RtspSettings(open_timeout_s=5))
    assert time.monotonic() - began < 2.0
    assert "secret" not in str(caught.value)
    assert f"rtsp://*:*@127.0.0.1:{port}/cam1" in str(caught.value)


def test_backoff_doubles_from_the_initial_wait_up_to_the_cap() -> None:
    settings = RtspSettings(backoff_initial_s=0.5, backoff_max_s=3.0)
    assert [settings.backoff_s(n) for n in range(1, 7)] == [0.5, 1.0, 2.0, 3.0, 3.0, 3.0]


# --- synchroniser --------------------------------------------------------------------------------


def test_instants_hold_each_cameras_fresh_frame_and_leave_stale_ones_out(tmp_path: Path) -> None:
    long_view = write_video(tmp_path / "c1.mp4", 6, statuses={2: "dropped"})  # 1 FPS, 6 s
    cross_view = write_folder(tmp_path / "c3", 3)  # 1 FPS, ends after 3 s
    fast_view = write_video(tmp_path / "c2.mp4", 24, fps=4.0)  # 4 FPS, 6 s
    sources = [
        VideoFileSource.from_twin("c1", long_view),
        ImageFolderSource("c3", cross_view, start=T0, fps=1.0),
        VideoFileSource("c2", fast_view, start=T0),
    ]
    instants = list(Synchroniser.replay(sources))
    for source in sources:
        source.close()
    assert [i.time for i in instants] == [T0 + timedelta(seconds=s) for s in range(7)]
    assert [sorted(i.frames) for i in instants] == [
        ["c1", "c2", "c3"],
        ["c1", "c2", "c3"],
        ["c2", "c3"],  # c1's frame 2 was dropped: its frame 1 is a second old, stale
        ["c1", "c2"],  # c3 has ended
        ["c1", "c2"],
        ["c1", "c2"],
        ["c2"],  # c2's last frame, at 5.75 s, is still fresh at 6 s; then all have ended
    ]
    assert instants[2].left_out == ("c1",)
    assert [index_of(i.frames["c1"]) for i in instants if "c1" in i.frames] == [0, 1, 3, 4, 5]
    assert [index_of(i.frames["c2"]) for i in instants] == [0, 4, 8, 12, 16, 20, 23]  # newest
    frame = instants[0].frames["c3"]
    assert frame.shape == (H, W, 3)
    assert frame.dtype == np.uint8
    assert tuple(frame[0, 0]) == (255, 0, 0)


def test_a_longer_staleness_limit_keeps_a_late_camera_in(tmp_path: Path) -> None:
    video = write_video(tmp_path / "c1.mp4", 4, statuses={2: "dropped"})
    with VideoFileSource.from_twin("c1", video) as source:
        sync = Synchroniser([source], ReplayClock(T0), stale_after_s=1.5, start=T0)
        # at 2 s frame 1 (a second old) stands in for the dropped one; at 4 s, frame 3 does
        assert [sorted(i.frames) for i in sync] == [["c1"]] * 5


def test_a_synchroniser_needs_one_source_per_camera(tmp_path: Path) -> None:
    folder = write_folder(tmp_path / "c3", 1)
    twice = [ImageFolderSource("c3", folder, start=T0, fps=1) for _ in range(2)]
    with pytest.raises(ValueError, match="two sources for one camera"):
        Synchroniser(twice, ReplayClock(T0))


def test_a_real_pace_replay_is_paced_by_the_wall_clock(tmp_path: Path) -> None:
    folder = write_folder(tmp_path / "c3", 3)
    source = ImageFolderSource("c3", folder, start=T0, fps=10.0)
    began = time.monotonic()
    instants = list(Synchroniser.replay([source], realtime=True, period_s=0.1))
    assert time.monotonic() - began >= 0.19
    assert [index_of(i.frames["c3"]) for i in instants if "c3" in i.frames] == [0, 1, 2]
