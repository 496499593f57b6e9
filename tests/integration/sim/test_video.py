"""Twin video on disk: an H.264 MP4 per camera that ffprobe and OpenCV read back frame for frame,
a timestamps file that names every frame's time and status, and a contact sheet over it."""

from __future__ import annotations

import json
import subprocess
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from backend.domain.site import parse_site
from backend.domain.timestamps import format_time
from sim.annotate import frame_record
from sim.effects import Realism
from sim.examples import moving_snapshots
from sim.layout import default_cameras
from sim.preview import preview_run
from sim.render import Renderer
from sim.video import VideoError, VideoWriter, timestamps_path

SITE_FILE = Path(__file__).resolve().parents[3] / "backend" / "sites" / "paper-shop.yaml"
FRAMES = 24
FAULTS = replace(Realism(), dropouts=((5.0, 8.0),), frozen=((12.0, 15.0),))


def ffprobe(video: Path) -> dict[str, Any]:
    result = subprocess.run(
        ["/usr/bin/ffprobe", "-v", "error", "-select_streams", "v:0", "-count_frames",
         "-show_entries", "stream=codec_name,pix_fmt,width,height,r_frame_rate,nb_read_frames",
         "-of", "json", str(video)],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    stream: dict[str, Any] = json.loads(result.stdout)["streams"][0]
    return stream


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short generated run: three cameras, c1 with a dropout and a freeze."""
    out = tmp_path_factory.mktemp("run")
    site = parse_site(SITE_FILE.read_text(), str(SITE_FILE))
    cameras = default_cameras()
    renderer = Renderer(site, cameras, {"c1": FAULTS, "c2": Realism(), "c3": Realism()}, seed=2)
    writers = {c.camera_id: VideoWriter(out / "cameras" / f"{c.camera_id}.mp4", 640, 480, 1.0)
               for c in cameras}  # fmt: skip
    (out / "truth" / "annotations").mkdir(parents=True)
    logs = {c.camera_id: (out / "truth" / "annotations" / f"{c.camera_id}.jsonl").open("w")
            for c in cameras}  # fmt: skip
    for index, snapshot in enumerate(moving_snapshots(FRAMES)):
        for camera_id, frame in renderer.render(snapshot).items():
            writers[camera_id].write(frame.image, frame.time, frame.status)
            record = frame_record(
                index, frame.time, frame.status, frame.offset_px, frame.annotations
            )
            logs[camera_id].write(json.dumps(record) + "\n")
    for writer in writers.values():
        writer.close()
    for log in logs.values():
        log.close()
    return out


@pytest.mark.parametrize("camera_id", ["c1", "c2", "c3"])
def test_each_camera_is_an_h264_mp4_with_every_frame_at_the_camera_rate(
    run: Path, camera_id: str
) -> None:
    stream = ffprobe(run / "cameras" / f"{camera_id}.mp4")
    assert stream["codec_name"] == "h264"
    assert stream["pix_fmt"] == "yuv420p"
    assert (stream["width"], stream["height"]) == (640, 480)
    assert stream["r_frame_rate"] == "1/1"
    assert int(stream["nb_read_frames"]) == FRAMES


def test_opencv_reads_back_every_frame_and_dropped_ones_are_black(run: Path) -> None:
    capture = cv2.VideoCapture(str(run / "cameras" / "c1.mp4"))
    assert capture.isOpened()
    frames = []
    while True:
        ok, image = capture.read()
        if not ok:
            break
        frames.append(image)
    capture.release()
    assert len(frames) == FRAMES
    assert all(frames[i].max() < 12 for i in (5, 6, 7))  # the dropout, after H.264
    assert all(frames[i].mean() > 30 for i in (4, 8))
    held = [np.abs(frames[i].astype(int) - frames[11]).mean() for i in (12, 13, 14)]
    assert max(held) < 1.5  # the frozen frames repeat frame 11
    assert np.abs(frames[16].astype(int) - frames[11]).mean() > max(held)


def test_the_timestamps_file_has_one_line_per_frame_with_its_status(run: Path) -> None:
    video = run / "cameras" / "c1.mp4"
    lines = [json.loads(line) for line in timestamps_path(video).read_text().splitlines()]
    snapshots = moving_snapshots(FRAMES)
    assert [line["frame"] for line in lines] == list(range(FRAMES))
    assert [line["time"] for line in lines] == [format_time(s.time) for s in snapshots]
    statuses = [line["status"] for line in lines]
    assert [i for i, s in enumerate(statuses) if s == "dropped"] == [5, 6, 7]
    assert [i for i, s in enumerate(statuses) if s == "frozen"] == [12, 13, 14]
    c2 = timestamps_path(run / "cameras" / "c2.mp4").read_text().splitlines()
    assert {json.loads(line)["status"] for line in c2} == {"ok"}


def test_the_contact_sheet_shows_each_camera(run: Path) -> None:
    sheets = preview_run(run, count=8)
    assert [p.name for p in sheets] == ["c1.png", "c2.png", "c3.png"]
    sheet = cv2.imread(str(sheets[0]))
    assert sheet is not None
    assert sheet.shape == (2 * (240 + 16), 4 * 320, 3)
    assert sheet.std() > 10


def test_a_frame_of_the_wrong_size_is_refused_and_a_failing_encoder_is_reported(
    tmp_path: Path,
) -> None:
    writer = VideoWriter(tmp_path / "x.mp4", 64, 48, 1.0)
    with pytest.raises(ValueError, match="frame must be"):
        writer.write(np.zeros((48, 60, 3), np.uint8), moving_snapshots(1)[0].time)
    writer.close()
    with pytest.raises(VideoError, match="cannot start ffmpeg"):
        VideoWriter(tmp_path / "y.mp4", 64, 48, 1.0, ffmpeg=str(tmp_path / "no-ffmpeg"))
