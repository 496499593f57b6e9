"""Streaming activity proposals (paper eq. 4): a crane's stationary runs on the floorplan, each
finalized by the first fix that moves further than theta.

Most of these specify the mechanics on the raw fixes (``eq4()``: no smoothing); the last ones
specify the smoothed track the pipeline uses (the median of the crane's latest fixes)."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Literal

import pytest

from backend.domain.events import CranePosition
from workers.proposal import (
    MAX_GAP_S,
    MAX_OCCLUSION_S,
    REAPPEAR_MM,
    SMOOTHING_FIXES,
    ProposalError,
    ProposalTracker,
)

T0 = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)
THETA = 800.0
Quality = Literal["multi_view", "single_view", "predicted"]


def fix(
    second: float,
    x: float,
    y: float = 8000.0,
    z: float = 1800.0,
    crane: str = "crane-1",
    quality: Quality = "multi_view",
) -> CranePosition:
    return CranePosition(
        time=T0 + timedelta(seconds=second), crane=crane, x=x, y=y, z=z, quality=quality
    )


def eq4(
    *,
    max_gap_s: float = MAX_GAP_S,
    max_occlusion_s: float = MAX_OCCLUSION_S,
    reappear_mm: float = REAPPEAR_MM,
    passages: bool = False,
) -> ProposalTracker:
    """A tracker testing the raw fixes, as the paper's eq. 4 does (no smoothing)."""
    return ProposalTracker(
        THETA,
        max_gap_s=max_gap_s,
        max_occlusion_s=max_occlusion_s,
        reappear_mm=reappear_mm,
        smoothing_fixes=1,
        passages=passages,
    )


def test_a_stop_between_two_moves_is_one_proposal_finalized_by_the_first_move() -> None:
    tracker = eq4()
    xs = [0, 2000, 4000, 5000, 5300, 5100, 5400, 5200, 7000, 9000]  # stands from t=3 to t=7
    closed = [p for t, x in enumerate(xs) for p in tracker.update(fix(t, x))]
    assert len(closed) == 1
    (stop,) = closed
    assert stop.crane == "crane-1"
    assert (stop.start, stop.end) == (T0 + timedelta(seconds=3), T0 + timedelta(seconds=7))
    assert [f.x for f in stop.fixes] == [5000, 5300, 5100, 5400, 5200]
    assert stop.duration_s == 4.0
    assert tracker.open_run("crane-1") is None, "a run of one fix is not an interval yet"


def test_a_step_of_exactly_theta_stays_in_the_run() -> None:
    tracker = eq4()
    for t, x in enumerate([0.0, THETA, 2 * THETA]):
        assert tracker.update(fix(t, x)) == ()
    still = tracker.open_run("crane-1")
    assert still is not None
    assert len(still.fixes) == 3


def test_the_hoist_moving_does_not_break_a_stop() -> None:
    tracker = eq4()
    for t, z in enumerate([1800.0, 900.0, 200.0, 900.0, 1800.0]):  # lowered to grasp, raised
        assert tracker.update(fix(t, 5000.0, z=z)) == ()
    (closed,) = tracker.update(fix(5, 8000.0))
    assert len(closed.fixes) == 5


def test_predicted_fixes_neither_extend_nor_break_a_run_and_a_long_gap_ends_it() -> None:
    tracker = eq4(max_gap_s=3.0)
    tracker.update(fix(0, 5000))
    tracker.update(fix(1, 5100))
    for t in (2, 3, 4, 5):
        assert tracker.update(fix(t, 5100, quality="predicted")) == ()
    # 5 s after the last real fix, and 3 m away: it drove off while unseen; the run has ended
    (closed,) = tracker.update(fix(6, 8100))
    assert closed.end == T0 + timedelta(seconds=1)
    assert [f.x for f in closed.fixes] == [5000, 5100]
    assert closed.hidden == ()


def test_a_crane_hidden_at_its_stop_that_reappears_where_it_vanished_stays_in_one_run() -> None:
    # A crane reaching into a furnace: its trolley drives in at 500 mm/s and out of sight for
    # half a minute, and comes out where it went in. The hidden stretch is the handling.
    tracker = eq4()
    ys = [15800, 16300, 16800, 17300, 17800]
    for t, y in enumerate(ys):
        assert tracker.update(fix(t, 27000, y)) == ()
    for t in range(5, 10):
        assert tracker.update(fix(t, 27000, 17800, quality="predicted")) == ()
    back = [(40, 17000), (41, 16500), (42, 16000), (43, 15800)]
    for t, y in back:
        assert tracker.update(fix(t, 27000, y)) == ()
    (closed,) = tracker.update(fix(44, 29000, 15000))  # drives off
    assert (closed.start, closed.end) == (T0, T0 + timedelta(seconds=43))
    assert len(closed.fixes) == 9
    hidden = (T0 + timedelta(seconds=4), T0 + timedelta(seconds=40))
    assert closed.hidden == (hidden,)
    assert closed.longest_hidden == hidden


@pytest.mark.parametrize(
    ("gap_s", "reappears_at", "one_run"),
    [
        (30, 27000 + REAPPEAR_MM, True),
        (30, 27000 + REAPPEAR_MM + 1, False),
        (MAX_OCCLUSION_S, 27000, True),
        (MAX_OCCLUSION_S + 1, 27000, False),
    ],
)
def test_a_hidden_crane_stays_in_its_run_only_if_it_reappears_near_and_soon(
    gap_s: float, reappears_at: float, one_run: bool
) -> None:
    tracker = eq4()
    tracker.update(fix(0, 27000))
    tracker.update(fix(1, 27000))
    closed = tracker.update(fix(1 + gap_s, reappears_at))
    assert (closed == ()) == one_run
    assert all(p.hidden == () for p in closed)


def test_cranes_are_tracked_apart_and_the_end_of_the_stream_closes_every_run() -> None:
    tracker = eq4()
    for t in range(3):
        tracker.update(fix(t, 5000, crane="crane-1"))
        tracker.update(fix(t, 20000 + 3000 * t, crane="crane-2"))  # crane-2 keeps moving
    closed = tracker.close_all()
    assert [(p.crane, len(p.fixes)) for p in closed] == [("crane-1", 3)]
    assert tracker.open_run("crane-1") is None


def test_telemetry_out_of_order_is_refused_naming_the_crane() -> None:
    tracker = eq4()
    tracker.update(fix(5, 5000))
    with pytest.raises(ProposalError, match=r"crane-1: telemetry at .* does not follow"):
        tracker.update(fix(5, 5000))


@pytest.mark.parametrize(
    "bad",
    [
        {"theta_mm": 0.0},
        {"theta_mm": 800.0, "max_gap_s": -1.0},
        {"theta_mm": 800.0, "max_occlusion_s": 0.0},
        {"theta_mm": 800.0, "reappear_mm": 0.0},
    ],
)
def test_a_threshold_that_is_not_positive_is_refused(bad: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="must be positive"):
        ProposalTracker(
            bad["theta_mm"],
            max_gap_s=bad.get("max_gap_s", MAX_GAP_S),
            max_occlusion_s=bad.get("max_occlusion_s", MAX_OCCLUSION_S),
            reappear_mm=bad.get("reappear_mm", REAPPEAR_MM),
        )


def test_a_smoothing_window_of_no_fixes_is_refused() -> None:
    with pytest.raises(ValueError, match="smoothing_fixes must be 1 or more, got 0"):
        ProposalTracker(THETA, smoothing_fixes=0)


def reach_into_a_furnace(tracker: ProposalTracker) -> None:
    """crane-1 stands at a furnace door (t 0-4), then is hidden inside from t = 5."""
    for t, y in enumerate([15800, 16300, 16800, 17300, 17800]):
        tracker.update(fix(t, 27000, y))


def test_a_far_one_view_sighting_of_a_hidden_crane_is_set_aside_when_it_comes_back() -> None:
    # inside the furnace; a weak false crane where it parks, 30 m off, is given to it by one view
    tracker = eq4()
    reach_into_a_furnace(tracker)
    for t in (20, 21, 24):
        assert tracker.update(fix(t, 57000, 8500, quality="single_view")) == ()
    suspended = tracker.open_run("crane-1")
    assert suspended is not None
    assert suspended.outliers == tuple(T0 + timedelta(seconds=t) for t in (20, 21, 24))
    assert tracker.update(fix(40, 27000, 17000)) == ()  # comes out where it went in
    (closed,) = tracker.update(fix(45, 31000, 15000))  # drives off
    assert (closed.start, closed.end) == (T0, T0 + timedelta(seconds=40))
    assert [f.time for f in closed.fixes][-1] == T0 + timedelta(seconds=40)
    assert closed.outliers == tuple(T0 + timedelta(seconds=t) for t in (20, 21, 24))
    assert closed.hidden == ((T0 + timedelta(seconds=4), T0 + timedelta(seconds=40)),)


def test_a_crane_confirmed_elsewhere_by_two_views_ends_its_suspended_run() -> None:
    tracker = eq4()
    reach_into_a_furnace(tracker)
    assert tracker.update(fix(20, 57000, 8500, quality="single_view")) == ()
    assert tracker.update(fix(21, 57100, 8500, quality="single_view")) == ()
    (ended,) = tracker.update(fix(22, 57000, 8600))  # multi-view: it is really there
    assert (ended.start, ended.end) == (T0, T0 + timedelta(seconds=4))
    assert ended.outliers == ()
    now = tracker.open_run("crane-1")
    assert now is not None
    assert [f.time for f in now.fixes] == [T0 + timedelta(seconds=t) for t in (20, 21, 22)]


def test_a_suspended_run_ends_once_the_crane_has_been_away_longer_than_an_occlusion() -> None:
    tracker = eq4()
    reach_into_a_furnace(tracker)
    late = 4 + MAX_OCCLUSION_S
    assert tracker.update(fix(20, 57000, 8500, quality="single_view")) == ()
    assert tracker.update(fix(late, 57000, 8500, quality="single_view")) == ()
    (ended,) = tracker.update(fix(late + 1, 57000, 8500, quality="single_view"))
    assert ended.end == T0 + timedelta(seconds=4)
    # nor can it come back to that run any more: going back ends the stand it made elsewhere
    (elsewhere,) = tracker.update(fix(late + 2, 27000, 17000))
    assert elsewhere.start == T0 + timedelta(seconds=20)
    assert elsewhere.outliers == ()


def test_a_stand_seen_elsewhere_while_suspended_counts_only_if_the_crane_left() -> None:
    left = eq4()
    reach_into_a_furnace(left)
    for t in (20, 21, 22):
        left.update(fix(t, 57000, 8500, quality="single_view"))
    assert left.update(fix(23, 50000, 8500, quality="single_view")) == ()  # moves on
    proposals = left.update(fix(24, 45000, 8500))  # two views confirm it
    assert [(p.start, p.end) for p in proposals] == [
        (T0, T0 + timedelta(seconds=4)),
        (T0 + timedelta(seconds=20), T0 + timedelta(seconds=22)),
    ]

    back = eq4()
    reach_into_a_furnace(back)
    for t in (20, 21, 22):
        back.update(fix(t, 57000, 8500, quality="single_view"))
    back.update(fix(23, 50000, 8500, quality="single_view"))
    assert back.update(fix(40, 27000, 17000)) == ()
    (closed,) = back.close_all()
    assert closed.outliers == tuple(T0 + timedelta(seconds=t) for t in (20, 21, 22, 23))


def test_a_far_multi_view_fix_or_a_near_hidden_gap_ends_or_keeps_the_run_as_before() -> None:
    multi = eq4()
    reach_into_a_furnace(multi)
    (ended,) = multi.update(fix(20, 57000, 8500))
    assert ended.end == T0 + timedelta(seconds=4)
    brief = eq4()  # seen again within max_gap_s: eq. 4 as always
    reach_into_a_furnace(brief)
    (ended,) = brief.update(fix(6, 57000, 8500, quality="single_view"))
    assert ended.end == T0 + timedelta(seconds=4)


def test_the_end_of_the_stream_closes_a_suspended_run_and_what_was_seen_elsewhere() -> None:
    tracker = eq4()
    reach_into_a_furnace(tracker)
    for t in (20, 21):
        tracker.update(fix(t, 57000, 8500, quality="single_view"))
    closed = tracker.close_all()
    assert [(p.start, p.end) for p in closed] == [
        (T0, T0 + timedelta(seconds=4)),
        (T0 + timedelta(seconds=20), T0 + timedelta(seconds=21)),
    ]
    assert tracker.open_run("crane-1") is None


# --- passages -------------------------------------------------------------------------------


def drive_in_and_out_unseen(tracker: ProposalTracker) -> None:
    """A crane drives towards the press, drops out of sight 5 m before it, handles there unseen
    and comes back in sight at the press's front, driving off along the rails."""
    for t, y in enumerate([9000, 10000, 11000]):
        tracker.update(fix(t, 60000, y, quality="single_view"))


def test_a_crane_unseen_going_in_and_coming_out_leaves_a_passage_between_the_two() -> None:
    tracker = eq4(passages=True)
    drive_in_and_out_unseen(tracker)
    closed = list(tracker.update(fix(45, 60000, 15800, quality="single_view")))
    closed += tracker.update(fix(46, 58000, 15800, quality="single_view"))
    closed += tracker.update(fix(47, 56000, 15800))  # two views: it really left
    closed += tracker.close_all()
    passages = [p for p in closed if p.passage]
    assert [p.passage for p in closed].count(True) == 1
    (passage,) = passages
    assert (passage.start, passage.end) == (T0 + timedelta(seconds=2), T0 + timedelta(seconds=45))
    assert [(f.x, f.y) for f in passage.fixes] == [(60000, 11000), (60000, 15800)]
    assert passage.hidden == ((passage.start, passage.end),)
    assert all(not p.hidden for p in closed if not p.passage), "the stands around it hid nothing"


def test_passages_are_asked_for_and_need_a_hidden_stretch_between_two_places() -> None:
    unasked = eq4()
    drive_in_and_out_unseen(unasked)
    unasked.update(fix(45, 60000, 15800))
    assert not any(p.passage for p in unasked.close_all())

    def passages_of(*fixes: CranePosition) -> list[bool]:
        tracker = eq4(passages=True)
        drive_in_and_out_unseen(tracker)
        out = [p for f in fixes for p in tracker.update(f)] + tracker.close_all()
        return [p.passage for p in out if p.passage]

    assert passages_of(fix(45, 60000, 15800)) == [True], "multi-view back: a passage"
    one_view = fix(45, 60000, 15800, quality="single_view")
    assert passages_of(one_view) == [True], "one view back, then the stream ends: a passage"
    assert passages_of(fix(8, 60000, 15800)) == [], "seen again within max_gap_s: a move"
    late = 2 + MAX_OCCLUSION_S + 1
    assert passages_of(fix(late, 60000, 15800)) == [], "away longer than an occlusion"
    near = 11000 + REAPPEAR_MM
    assert passages_of(fix(45, 60000, near)) == [], "back where it vanished: one hidden stand"
    # seen far off by one view, then back where it vanished: that sighting was not the crane
    assert passages_of(fix(20, 30000, 8000, quality="single_view"), fix(40, 60000, 11200)) == []


# --- the smoothed track -------------------------------------------------------------------


JITTERY_STAND = [5000, 5900, 5000, 4100, 5000, 5950, 5100, 4200, 5000, 5000]
"""A crane standing at x = 5 m seen by one far view: every other step is over theta."""


def test_one_view_jitter_over_theta_does_not_break_a_stand_on_the_smoothed_track() -> None:
    smoothed, raw = ProposalTracker(THETA), eq4()
    assert SMOOTHING_FIXES == smoothed.smoothing_fixes == 5
    for t, x in enumerate(JITTERY_STAND):
        assert smoothed.update(fix(t, x, quality="single_view")) == ()
        raw.update(fix(t, x, quality="single_view"))
    stand = smoothed.open_run("crane-1")
    assert stand is not None
    assert [f.x for f in stand.fixes] == JITTERY_STAND, "the proposal keeps the raw fixes"
    broken = raw.open_run("crane-1")
    assert broken is not None
    assert len(broken.fixes) < len(JITTERY_STAND), "on the raw fixes the jitter breaks the stand"


def test_the_smoothed_track_ends_a_stand_two_fixes_after_the_crane_drives_off() -> None:
    tracker = ProposalTracker(THETA)
    xs = [5000] * 6 + [7000, 9000, 11000, 13000]
    closed = [p for t, x in enumerate(xs) for p in tracker.update(fix(t, x))]
    (stand,) = closed
    assert [f.x for f in stand.fixes] == [5000] * 6 + [7000, 9000]
    assert stand.end == T0 + timedelta(seconds=7)


def test_one_stray_fix_far_off_neither_breaks_nor_moves_a_smoothed_stand() -> None:
    tracker = ProposalTracker(THETA)
    xs = [5000, 5000, 5000, 57000, 5000, 5000]  # one view took a ghost for the crane at t = 3
    for t, x in enumerate(xs):
        assert tracker.update(fix(t, x, quality="single_view")) == ()
    stand = tracker.open_run("crane-1")
    assert stand is not None
    assert len(stand.fixes) == 6


def test_a_crane_coming_out_of_a_furnace_is_judged_by_where_it_stood_before_it_went_in() -> None:
    # hidden 35 s; its first fix out is 1.4 m nearer the door than its last fix in, and the
    # fixes after it jitter by a metre: the median spans the hidden stretch
    tracker = ProposalTracker(THETA)
    reach_into_a_furnace(tracker)
    for t, y in [(40, 16400), (41, 15600), (42, 16500), (43, 15800), (44, 15900)]:
        assert tracker.update(fix(t, 27000, y, quality="single_view")) == ()
    stand = tracker.open_run("crane-1")
    assert stand is not None
    assert (stand.start, stand.end) == (T0, T0 + timedelta(seconds=44))
    assert stand.hidden == ((T0 + timedelta(seconds=4), T0 + timedelta(seconds=40)),)
