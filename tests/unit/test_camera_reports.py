"""Camera reports: annotated frames, their pace, and a delivery that never holds perception up."""

from __future__ import annotations

import threading
from datetime import UTC, datetime
from typing import get_args

import cv2
import numpy as np
from numpy.typing import NDArray

from backend.camera_board import CameraStateName
from workers.camera_reports import CameraReporter, CameraUpdate, annotated_jpeg, report_json
from workers.detections import CRANE
from workers.localization import Observation, StepAssignment
from workers.perception import PerceptionStep
from workers.sources import CameraHealth, CameraState
from workers.tracking import Track

T0 = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)


def health(camera: str = "c1", error: str | None = None) -> CameraHealth:
    return CameraHealth(camera, "rtsp://*:*@cam/1", CameraState.LIVE, 7, 1.0, T0, 0, error, 0.0)


def crane_track(track_id: int = 3, *, confirmed: bool = True) -> Track:
    keypoints = np.array([[200.0, 120.0, 0.9], [180.0, 170.0, 0.9], [220.0, 170.0, 0.2]])
    return Track(
        track_id=track_id,
        class_id=CRANE,
        box_xyxy=np.array([170.0, 100.0, 230.0, 180.0]),
        keypoints=keypoints,
        score=0.93,
        hits=5,
        age=5,
        frames_since_update=0,
        confirmed=confirmed,
    )


def step(*tracks: Track) -> PerceptionStep:
    observed = {"crane-1": (Observation("c1", 3, (200.0, 170.0)),)}
    return PerceptionStep(
        time=T0,
        detections={},
        tracks={"c1": list(tracks)},
        positions=[],
        assignment=StepAssignment(observations=observed, unassigned=(), searched=True),
    )


def decode(jpeg: bytes) -> NDArray[np.uint8]:
    image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None, "not a JPEG"
    return image.astype(np.uint8)


def test_the_frame_comes_back_as_a_jpeg_of_its_own_size_with_the_track_drawn() -> None:
    image = np.full((240, 320, 3), 40, np.uint8)

    jpeg = annotated_jpeg(image, step(crane_track()), "c1")

    decoded = decode(jpeg)
    assert decoded.shape == (240, 320, 3)
    edge, inside = decoded[140, 170].astype(int), decoded[140, 200].astype(int)
    assert abs(edge - 40).max() > 60  # the box's left edge is drawn in the crane colour
    assert abs(inside - 40).max() < 20  # and its inside is the frame as it was


def test_an_unconfirmed_track_is_not_drawn() -> None:
    image = np.full((240, 320, 3), 40, np.uint8)

    jpeg = annotated_jpeg(image, step(crane_track(confirmed=False)), "c1")

    decoded = decode(jpeg)
    assert abs(decoded.astype(int) - 40).max() < 20


def test_health_is_sent_with_credentials_redacted() -> None:
    sent = report_json(health(error="open rtsp://admin:hunter2@10.0.0.5/s failed"))

    assert "hunter2" not in str(sent)
    assert sent["state"] == "live"
    assert sent["frames_received"] == 7


class Ticks:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_health_and_frames_go_at_their_own_pace() -> None:
    delivered: list[CameraUpdate] = []
    clock = Ticks()
    reporter = CameraReporter(delivered.append, health_every_s=2, frame_every_s=5, clock=clock)
    frames = {"c1": np.zeros((48, 64, 3), np.uint8)}

    for second in range(11):
        clock.now = float(second)
        reporter.offer([health()], frames, step())

    # seconds 0, 2, 4, 5, 6, 8, 10: health every 2 s, frames every 5 s, each only when due
    assert [bool(u.health) for u in delivered] == [True, True, True, False, True, True, True]
    assert [sorted(u.frames) for u in delivered] == [["c1"], [], [], ["c1"], [], [], ["c1"]]


def test_a_failing_delivery_is_logged_and_the_step_goes_on() -> None:
    def broken(update: CameraUpdate) -> None:
        raise ConnectionError("backend gone")

    reporter = CameraReporter(broken)

    reporter.offer([health()])  # no exception reaches the pipeline


def test_a_blocked_delivery_keeps_only_the_newest_report_waiting() -> None:
    release, first_taken = threading.Event(), threading.Event()
    delivered: list[CameraUpdate] = []

    def slow(update: CameraUpdate) -> None:
        first_taken.set()
        release.wait(5)
        delivered.append(update)

    clock = Ticks()
    reporter = CameraReporter(slow, health_every_s=1, clock=clock)
    reporter.start()
    reporter.offer([health("c1")])
    assert first_taken.wait(5)
    for second, camera in ((1.0, "c2"), (2.0, "c3")):  # both wait while the first is delivered
        clock.now = second
        reporter.offer([health(camera)])
    release.set()
    reporter.stop()

    assert [u.health[0].camera_id for u in delivered] == ["c1", "c3"]


def test_the_backend_takes_every_state_a_worker_reports() -> None:
    assert set(get_args(CameraStateName)) == {state.value for state in CameraState}
