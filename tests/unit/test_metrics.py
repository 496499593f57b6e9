"""Specification of the validation metrics (paper section 4.3, equation 12; Fig. 9 and 10)."""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta
from functools import cache
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.domain.events import DerivedEvent, DerivedType
from backend.domain.metrics import (
    DEFAULT_TOLERANCES_S,
    EdaPoint,
    EntityKind,
    Latency,
    LocalizationError,
    crane_eda_by_place,
    detection_latency,
    eda_curve,
    evaluate,
    localization_error,
    match_on_line,
    quantile,
)

T0 = datetime(2024, 10, 1, 6, 0, 0, tzinfo=UTC)


def ev(kind: DerivedType, at_s: float, **fields: Any) -> DerivedEvent:
    """A derived event ``at_s`` seconds after 06:00; ``recorded_s`` likewise."""
    recorded_s = fields.pop("recorded_s", None)
    if recorded_s is not None:
        fields["recorded"] = T0 + timedelta(seconds=recorded_s)
    return DerivedEvent(type=kind, time=T0 + timedelta(seconds=at_s), **fields)


def grasp(at_s: float, crane: str = "crane-1", workpiece: str = "WP11", **f: Any) -> DerivedEvent:
    return ev("Grasp", at_s, crane=crane, workpiece=workpiece, **f)


def release(at_s: float, crane: str = "crane-1", workpiece: str = "WP11", **f: Any) -> DerivedEvent:
    return ev("Release", at_s, crane=crane, workpiece=workpiece, **f)


def eda_at(
    truth: list[DerivedEvent], detected: list[DerivedEvent], kind: EntityKind, tol: float
) -> float:
    (point,) = eda_curve(truth, detected, kind, [tol])
    return point.eda


A_SHIFT = [
    ev("Incoming", 0, workpiece="WP11", x=1000.0, y=2000.0),
    grasp(100, x=1000.0, y=2000.0),
    release(200, x=30000.0, y=5000.0),
    grasp(300, crane="crane-2"),
    ev("Fail", 350, crane="crane-2"),
    ev("RecoverHolding", 400, crane="crane-2", workpiece="WP11"),
    release(500, crane="crane-2"),
    ev("None", 550, crane="crane-1"),
    ev("Outgoing", 600, workpiece="WP11"),
]


# --- EDA (eq. 12) -------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["crane", "workpiece"])
def test_perfect_detection_scores_one_at_every_tolerance(kind: EntityKind) -> None:
    points = eda_curve(A_SHIFT, list(A_SHIFT), kind)
    assert [p.tolerance_s for p in points] == list(DEFAULT_TOLERANCES_S)
    assert all(p.eda == 1.0 for p in points)


@pytest.mark.parametrize(
    ("tolerance_s", "expected"),
    [(0, 0.0), (5, 0.0), (9.999, 0.0), (10, 1.0), (11, 1.0), (60, 1.0)],
)
@pytest.mark.parametrize("shift_s", [10, -10])
def test_a_detection_off_by_10_s_matches_from_tolerance_10_upward(
    tolerance_s: float, expected: float, shift_s: float
) -> None:
    truth = [grasp(100)]
    detected = [grasp(100 + shift_s)]
    assert eda_at(truth, detected, "crane", tolerance_s) == expected
    assert eda_at(truth, detected, "workpiece", tolerance_s) == expected


def test_matching_is_one_to_one() -> None:
    assert eda_at([grasp(100)], [grasp(99), grasp(101)], "crane", 5) == 1.0
    assert eda_at([grasp(99), grasp(101)], [grasp(100)], "crane", 5) == 0.5


def test_matching_is_maximum_not_first_come() -> None:
    # A nearest-first pairing would give the detection at 104 to the truth at 105 and leave
    # the truth at 100 without its only candidate; the maximum matching pairs both.
    truth = [grasp(100), grasp(105)]
    detected = [grasp(104), grasp(109)]
    assert eda_at(truth, detected, "crane", 4) == 1.0


@pytest.mark.parametrize(
    ("detected", "kind"),
    [
        (grasp(100, crane="crane-2"), "crane"),
        (grasp(100, workpiece="WP12"), "workpiece"),
        (release(100), "crane"),
        (release(100), "workpiece"),
    ],
    ids=["wrong crane", "wrong workpiece", "wrong type for crane", "wrong type for workpiece"],
)
def test_a_different_entity_or_type_does_not_match(
    detected: DerivedEvent, kind: EntityKind
) -> None:
    assert eda_at([grasp(100)], [detected], kind, 60) == 0.0


def test_wrong_workpiece_still_counts_for_the_crane() -> None:
    truth, detected = [grasp(100)], [grasp(100, workpiece="WP12")]
    assert eda_at(truth, detected, "crane", 0) == 1.0
    assert eda_at(truth, detected, "workpiece", 0) == 0.0


@pytest.mark.parametrize("kind", ["crane", "workpiece"])
def test_recoveries_are_scored_as_release_and_grasp(kind: EntityKind) -> None:
    recover_idle = ev("RecoverIdle", 200, crane="crane-1", workpiece="WP11")
    recover_holding = ev("RecoverHolding", 100, crane="crane-1", workpiece="WP11")
    assert eda_at([release(200)], [recover_idle], kind, 0) == 1.0
    assert eda_at([recover_idle], [release(200)], kind, 0) == 1.0
    assert eda_at([grasp(100)], [recover_holding], kind, 0) == 1.0
    assert eda_at([grasp(100)], [recover_idle], kind, 60) == 0.0


def test_none_events_are_not_scored() -> None:
    nothing = ev("None", 100, crane="crane-1")
    (point,) = eda_curve([grasp(100), nothing], [grasp(100), nothing], "crane", [0])
    assert (point.truth_count, point.detected_count, point.matched) == (1, 1, 1)
    assert eda_at([nothing], [nothing], "crane", 0) == 1.0  # nothing scored on either side
    assert eda_at([nothing], [], "crane", 0) == 1.0


def test_incoming_and_outgoing_count_for_workpieces_only() -> None:
    truth = [ev("Incoming", 0, workpiece="WP11"), ev("Outgoing", 900, workpiece="WP11")]
    (crane,) = eda_curve(truth, truth, "crane", [0])
    (workpiece,) = eda_curve(truth, truth, "workpiece", [0])
    assert (crane.truth_count, crane.detected_count) == (0, 0)
    assert (workpiece.truth_count, workpiece.matched) == (2, 2)
    # Even an Incoming that names a crane is not a crane event.
    with_crane = [ev("Incoming", 0, workpiece="WP11", crane="crane-1")]
    assert eda_curve(with_crane, with_crane, "crane", [0])[0].truth_count == 0


def test_fail_is_scored_for_cranes_when_the_truth_annotates_it() -> None:
    fail = ev("Fail", 100, crane="crane-1")
    assert eda_at([fail, grasp(200)], [grasp(200)], "crane", 0) == 0.5
    assert eda_at([fail, grasp(200)], [fail, grasp(200)], "crane", 0) == 1.0
    # Truth without Fail: detected Fails are not scored (they cannot spoil an empty truth).
    (point,) = eda_curve([], [fail], "crane", [0])
    assert (point.detected_count, point.eda) == (0, 1.0)
    # Fail is never a workpiece event.
    assert eda_curve([fail], [fail], "workpiece", [0])[0].truth_count == 0


def test_an_event_without_the_entity_is_not_scored_for_that_kind() -> None:
    anonymous = ev("Grasp", 100, workpiece="WP11")
    assert eda_curve([anonymous], [anonymous], "crane", [0])[0].truth_count == 0
    assert eda_curve([anonymous], [anonymous], "workpiece", [0])[0].truth_count == 1


@pytest.mark.parametrize(
    ("truth", "detected", "expected"),
    [
        ([], [], 1.0),
        ([], [grasp(100)], 0.0),
        ([grasp(100)], [], 0.0),
    ],
    ids=["nothing to find, nothing found", "only spurious detections", "nothing detected"],
)
@pytest.mark.parametrize("kind", ["crane", "workpiece"])
def test_empty_cases(
    truth: list[DerivedEvent], detected: list[DerivedEvent], expected: float, kind: EntityKind
) -> None:
    assert eda_at(truth, detected, kind, 60) == expected


def test_the_crane_eda_splits_by_place_and_its_parts_add_up_to_the_whole() -> None:
    truth = [
        grasp(100, x=60000.0, y=17000.0),  # at the press
        release(200, x=5000.0, y=19000.0),  # in furnace 1
        grasp(300, x=61000.0, y=17500.0),  # the press again
        ev("Incoming", 50, workpiece="WP12", x=1000.0, y=1000.0),  # not a crane event
    ]
    detected = [grasp(105), release(260), grasp(330)]  # 5 s, 60 s and 30 s late

    def place(event: DerivedEvent) -> str:
        assert event.x is not None
        return "press" if event.x > 50000 else "furnace-1"

    press, furnace = crane_eda_by_place(truth, detected, place, [10, 33])
    assert (press.place, press.truth_count, press.matched, press.truth_indices) == (
        "press",
        2,
        (1, 2),
        (0, 2),
    )
    assert (furnace.place, furnace.truth_count, furnace.matched) == ("furnace-1", 1, (0, 0))
    whole = eda_curve(truth, detected, "crane", [10, 33])
    assert [p.matched for p in whole] == [1, 2]
    assert [p.truth_count for p in whole] == [press.truth_count + furnace.truth_count] * 2


def test_no_crane_event_in_the_truth_means_no_place() -> None:
    truth = [ev("Incoming", 0, workpiece="WP11", x=1.0, y=1.0)]
    assert crane_eda_by_place(truth, [grasp(5)], lambda e: "yard", [33]) == ()


def test_eda_point_to_json_writes_whole_seconds_as_integers() -> None:
    assert EdaPoint(10.0, 2, 3, 3).to_json() == {"tolerance_s": 10, "eda": 0.666667}
    assert EdaPoint(2.5, 1, 1, 1).to_json() == {"tolerance_s": 2.5, "eda": 1.0}
    assert isinstance(EdaPoint(0.0, 0, 0, 0).to_json()["tolerance_s"], int)


# --- matching against brute force ---------------------------------------------------------------


def brute_force_maximum(truth: list[int], detected: list[int], tol: int) -> int:
    """The size of a maximum one-to-one matching, by trying every assignment."""

    @cache
    def best(i: int, used: frozenset[int]) -> int:
        if i == len(truth):
            return 0
        result = best(i + 1, used)  # leave truth i unmatched
        for j, d in enumerate(detected):
            if j not in used and abs(d - truth[i]) <= tol:
                result = max(result, 1 + best(i + 1, used | {j}))
        return result

    return best(0, frozenset())


instants = st.lists(st.integers(min_value=0, max_value=30), max_size=7)


@given(truth=instants, detected=instants, tol=st.integers(min_value=0, max_value=6))
@settings(max_examples=400)
def test_the_sweep_finds_a_maximum_matching(
    truth: list[int], detected: list[int], tol: int
) -> None:
    pairs = match_on_line(truth, detected, tol)
    assert len(pairs) == brute_force_maximum(truth, detected, tol)
    assert len({i for i, _ in pairs}) == len({j for _, j in pairs}) == len(pairs)
    assert all(abs(detected[j] - truth[i]) <= tol for i, j in pairs)


event_types = st.sampled_from(
    ["Grasp", "Release", "None", "Fail", "RecoverIdle", "RecoverHolding", "Incoming", "Outgoing"]
)
random_events = st.lists(
    st.builds(
        lambda kind, at_s, crane, workpiece: ev(kind, at_s, crane=crane, workpiece=workpiece),
        event_types,
        st.integers(min_value=0, max_value=120),
        st.sampled_from([None, "crane-1", "crane-2"]),
        st.sampled_from([None, "WP11", "WP12"]),
    ),
    max_size=12,
)


@given(truth=random_events, detected=random_events)
@settings(max_examples=150, deadline=None)
def test_eda_never_decreases_with_the_tolerance(
    truth: list[DerivedEvent], detected: list[DerivedEvent]
) -> None:
    report = evaluate(truth, detected, range(0, 61, 3))
    for curve in (report.crane, report.workpiece):
        values = [p.eda for p in curve]
        assert values == sorted(values)
        assert all(0.0 <= v <= 1.0 for v in values)


# --- localization error at Release (Fig. 10) ----------------------------------------------------


def test_localization_error_on_a_hand_made_case() -> None:
    truth = [
        release(100, x=1000.0, y=1000.0),
        release(200, workpiece="WP12", x=5000.0, y=5000.0),
        ev("RecoverIdle", 300, crane="crane-1", workpiece="WP13", x=0.0, y=0.0),
        release(400, workpiece="WP14", x=0.0, y=0.0),  # detected without coordinates
        release(500, workpiece="WP15", x=0.0, y=0.0),  # detected too late
        grasp(600, x=0.0, y=0.0),  # not a Release
    ]
    detected = [
        release(101, x=1300.0, y=1400.0),  # 500 mm
        release(205, workpiece="WP12", x=5000.0, y=5000.0),  # 0 mm
        release(298, crane="crane-1", workpiece="WP13", x=600.0, y=800.0),  # 1000 mm
        release(400, workpiece="WP14"),
        release(520, workpiece="WP15", x=0.0, y=0.0),
        grasp(600, x=9000.0, y=0.0),
    ]
    errors = localization_error(truth, detected, 10)
    assert errors.errors_mm == pytest.approx((500.0, 0.0, 1000.0))
    assert errors.count == 3
    assert errors.mean_mm == pytest.approx(500.0)
    assert errors.std_mm == pytest.approx(math.sqrt((500.0**2 + 500.0**2) / 3))
    assert errors.share_under_800mm == pytest.approx(2 / 3)
    assert errors.to_json() == {
        "count": 3,
        "mean_mm": 500.0,
        "std_mm": 408.248,
        "share_under_800mm": 0.666667,
    }
    assert localization_error(truth, detected, 20).count == 4  # the late one now matches


def test_localization_pairs_need_the_same_crane_and_workpiece() -> None:
    truth = [release(100, x=0.0, y=0.0)]
    assert localization_error(truth, [release(100, crane="crane-2", x=0.0, y=0.0)], 60).count == 0
    assert localization_error(truth, [release(100, workpiece="WP12", x=0.0, y=0.0)], 60).count == 0


def test_an_error_of_exactly_800_mm_is_not_under_800_mm() -> None:
    assert LocalizationError((799.9, 800.0)).share_under_800mm == 0.5


def test_no_localization_pairs_gives_null_statistics() -> None:
    empty = localization_error([], [], 60)
    assert empty.to_json() == {
        "count": 0,
        "mean_mm": None,
        "std_mm": None,
        "share_under_800mm": None,
    }


# --- latency ------------------------------------------------------------------------------------


def test_latency_on_a_hand_made_case() -> None:
    truth = [
        ev("Incoming", 0, workpiece="WP11"),
        grasp(100),
        release(200),
        grasp(300, crane="crane-2", workpiece="WP12"),
        release(400, crane="crane-2", workpiece="WP12"),
    ]
    detected = [
        ev("Incoming", 0, workpiece="WP11", recorded_s=1),  # 1 s
        grasp(102, recorded_s=118),  # 18 s, matched as crane and as workpiece: counted once
        release(199, recorded_s=215),  # 15 s
        grasp(301, crane="crane-2", workpiece="WP12"),  # no 'recorded': not measured
        release(400, crane="crane-2", workpiece="WP12", recorded_s=430.5),  # 30.5 s
        grasp(900, recorded_s=901),  # unmatched: not measured
    ]
    latency = detection_latency(truth, detected, 10)
    assert latency is not None
    assert sorted(latency.latencies_s) == [1.0, 15.0, 18.0, 30.5]
    assert latency.median_s == pytest.approx(16.5)
    assert latency.p95_s == pytest.approx(float(np.percentile([1.0, 15.0, 18.0, 30.5], 95)))
    assert latency.mean_s == pytest.approx(64.5 / 4)
    assert latency.to_json() == {"count": 4, "median_s": 16.5, "p95_s": 28.625, "mean_s": 16.125}


def test_latency_is_measured_from_the_truth_time() -> None:
    latency = detection_latency([grasp(100)], [grasp(95, recorded_s=110)], 10)
    assert latency is not None
    assert latency.latencies_s == (10.0,)


def test_latency_is_null_when_no_matched_detection_is_recorded() -> None:
    assert detection_latency([grasp(100)], [grasp(100)], 60) is None
    assert detection_latency([grasp(100)], [grasp(500, recorded_s=501)], 60) is None
    assert detection_latency([], [], 60) is None


def test_a_latency_needs_a_measurement() -> None:
    with pytest.raises(ValueError, match="at least one"):
        Latency(())


@given(
    values=st.lists(
        st.floats(min_value=-1e6, max_value=1e6, allow_nan=False), min_size=1, max_size=30
    ),
    q=st.floats(min_value=0.0, max_value=1.0),
)
def test_quantile_agrees_with_numpy(values: list[float], q: float) -> None:
    assert quantile(values, q) == pytest.approx(float(np.quantile(values, q)), abs=1e-6)


# --- the whole report ---------------------------------------------------------------------------


def test_report_json_has_exactly_the_contract_shape() -> None:
    truth = [grasp(100, x=0.0, y=0.0), release(200, x=0.0, y=0.0)]
    detected = [grasp(103, recorded_s=120), release(200, x=300.0, y=400.0, recorded_s=220)]
    assert evaluate(truth, detected, [5, 0]).to_json() == {
        "eda": {
            "crane": [{"tolerance_s": 0, "eda": 0.5}, {"tolerance_s": 5, "eda": 1.0}],
            "workpiece": [{"tolerance_s": 0, "eda": 0.5}, {"tolerance_s": 5, "eda": 1.0}],
        },
        "localization": {"count": 1, "mean_mm": 500.0, "std_mm": 0.0, "share_under_800mm": 1.0},
        "latency": {"count": 2, "median_s": 20.0, "p95_s": 20.0, "mean_s": 20.0},
    }


def test_report_tolerances_are_sorted_and_unique_and_the_largest_drives_localization() -> None:
    report = evaluate([release(100, x=0.0, y=0.0)], [release(130, x=0.0, y=0.0)], [30, 0, 30])
    assert [p.tolerance_s for p in report.crane] == [0.0, 30.0]
    assert report.localization.count == 1


@pytest.mark.parametrize("tolerances", [[], [-1], [math.inf], [math.nan]])
def test_report_refuses_bad_tolerances(tolerances: list[float]) -> None:
    with pytest.raises(ValueError, match="tolerance"):
        evaluate([], [], tolerances)


def test_the_sweep_refuses_a_negative_tolerance() -> None:
    with pytest.raises(ValueError, match="tolerance"):
        match_on_line([0], [0], -1)
