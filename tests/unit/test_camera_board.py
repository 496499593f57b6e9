"""The camera board: the newest report and frame per camera, judged by how old the report is."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import pytest

from backend.camera_board import (
    STALE_AFTER_S,
    CameraBoard,
    CameraFrame,
    CameraReport,
    UnknownCamera,
)

T0 = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)


class Clock:
    def __init__(self) -> None:
        self.now = T0

    def __call__(self) -> datetime:
        return self.now


def report(camera: str, state: str = "live", fps: float = 1.0) -> CameraReport:
    return CameraReport(camera, state, fps, 10, T0, 0, None)  # type: ignore[arg-type]


def test_a_camera_never_reported_is_unknown() -> None:
    board = CameraBoard(["c1", "c2"], Clock())
    board.report([report("c1")])

    assert [(s.camera, s.state) for s in board.statuses()] == [("c1", "live"), ("c2", "unknown")]
    assert board.fps() == {"c1": 1.0, "c2": 0.0}
    assert board.up() == {"c1": 1.0, "c2": 0.0}


def test_a_report_older_than_the_limit_is_no_longer_the_cameras_state() -> None:
    clock = Clock()
    board = CameraBoard(["c1"], clock)
    board.report([report("c1", fps=1.0)])

    clock.now = T0 + timedelta(seconds=STALE_AFTER_S)
    assert board.statuses()[0].state == "live"
    clock.now = T0 + timedelta(seconds=STALE_AFTER_S + 0.001)
    (status,) = board.statuses()
    assert status.state == "unknown"
    assert status.report is not None
    assert status.reported_at == T0
    assert board.fps() == {"c1": 0.0}


def test_a_report_naming_an_unknown_camera_keeps_nothing_from_its_batch() -> None:
    board = CameraBoard(["c1"], Clock())

    with pytest.raises(UnknownCamera):
        board.report([report("c1"), report("c9")])

    assert board.statuses()[0].state == "unknown"


def test_an_older_frame_arriving_late_does_not_replace_a_newer_one() -> None:
    board = CameraBoard(["c1"], Clock())
    board.show_frame("c1", CameraFrame(T0 + timedelta(seconds=5), b"newer"))
    board.show_frame("c1", CameraFrame(T0, b"older"))

    frame = board.frame("c1")
    assert frame is not None
    assert frame.jpeg == b"newer"
    assert board.statuses()[0].frame_time == T0 + timedelta(seconds=5)
    with pytest.raises(UnknownCamera):
        board.frame("c9")
