"""Which cameras showed a crane at an instant, by a run's annotations
(``sim.recording.RunRecording.cameras_seeing``): what ``sim evaluate`` counts the true handlings
by, so that a handling no camera could see is told apart from one the pipeline missed."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from pathlib import Path

from sim.annotate import Annotation, Keypoint
from sim.recording import CameraRecording, RecordedFrame, RunRecording

START = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)


def crane(visibility: int) -> Annotation:
    tips = (Keypoint("gripper_centre", 10.0, 10.0, visibility),)  # type: ignore[arg-type]
    return Annotation("crane", "crane-1", (0.0, 0.0, 20.0, 20.0), tips)


def camera(camera_id: str, seen: dict[int, int]) -> CameraRecording:
    """Frames at 0, 1, ... 9 s; crane-1 annotated at the seconds of ``seen`` with that
    visibility (2 seen, 1 hidden behind something, 0 outside the frame but its box inside)."""
    frames = tuple(
        RecordedFrame(k, START + timedelta(seconds=k), "ok", (crane(seen[k]),) if k in seen else ())
        for k in range(10)
    )
    return CameraRecording(camera_id, Path(f"{camera_id}.mp4"), frames)


RUN = RunRecording(
    "run",
    Path("run"),
    (camera("c1", {3: 2, 4: 2}), camera("c2", {3: 1, 7: 0}), camera("c3", {9: 2})),
    (),
)


def test_a_camera_shows_the_crane_when_its_nearest_frame_holds_it_unhidden() -> None:
    assert RUN.cameras_seeing("crane-1", START + timedelta(seconds=3)) == ("c1",)
    assert RUN.cameras_seeing("crane-1", START + timedelta(seconds=3.4)) == ("c1",)
    assert RUN.cameras_seeing("crane-1", START + timedelta(seconds=5.6)) == ()


def test_a_crane_hidden_behind_something_is_not_shown_but_a_sliver_at_the_edge_is() -> None:
    # c2 at 3 s: the crane's keypoints are all behind other geometry
    assert "c2" not in RUN.cameras_seeing("crane-1", START + timedelta(seconds=3))
    # c2 at 7 s: its box reaches into the frame, its keypoints lie outside it
    assert RUN.cameras_seeing("crane-1", START + timedelta(seconds=7)) == ("c2",)


def test_an_instant_outside_the_recording_takes_the_first_or_last_frame() -> None:
    assert RUN.cameras_seeing("crane-1", START - timedelta(seconds=30)) == ()
    assert RUN.cameras_seeing("crane-1", START + timedelta(seconds=60)) == ("c3",)


def test_a_crane_no_frame_holds_is_shown_by_no_camera() -> None:
    assert RUN.cameras_seeing("crane-2", START + timedelta(seconds=3)) == ()
