"""Crane drives move time-optimally within their speed and acceleration limits (sim.kinematics)."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sim.kinematics import (
    AxisLimits,
    AxisProfile,
    CraneLimits,
    CraneMove,
    max_step_displacement_mm,
)

BRIDGE = AxisLimits(1200, 300)
TROLLEY = AxisLimits(500, 250)
HOIST = AxisLimits(150, 200)
CRANE = CraneLimits(BRIDGE, TROLLEY, HOIST)

positions = st.floats(min_value=-70_000, max_value=70_000, allow_nan=False)
speeds = st.floats(min_value=50, max_value=3000)
accels = st.floats(min_value=50, max_value=1000)


@pytest.mark.parametrize(
    ("distance_mm", "expected_s", "shape"),
    [
        (0.0, 0.0, "no move"),
        (1200.0, 2 * math.sqrt(1200 / 300), "triangular: never reaches top speed"),
        (4800.0, 8.0, "exactly reaches top speed"),
        (30_000.0, 30_000 / 1200 + 1200 / 300, "trapezoidal: cruises"),
    ],
)
def test_a_bridge_move_lasts_the_time_optimal_duration(
    distance_mm: float, expected_s: float, shape: str
) -> None:
    profile = AxisProfile(1000.0, 1000.0 + distance_mm, BRIDGE)
    assert profile.duration_s == pytest.approx(expected_s), shape
    assert profile.position_mm(profile.duration_s) == pytest.approx(1000.0 + distance_mm)


@given(start=positions, end=positions, speed=speeds, accel=accels)
def test_a_drive_goes_rest_to_rest_within_its_limits(
    start: float, end: float, speed: float, accel: float
) -> None:
    profile = AxisProfile(start, end, AxisLimits(speed, accel))
    total = profile.duration_s
    distance = abs(end - start)
    assert profile.position_mm(-1.0) == start
    assert profile.position_mm(total + 1.0) == pytest.approx(end, abs=1e-6)
    # no faster than either limit allows, and exactly the bang-coast-bang time
    assert total >= max(distance / speed, 2 * math.sqrt(distance / accel)) - 1e-9
    # sampled by finite differences only where a step's square is a float: a move of 5e-324 mm
    # (Hypothesis found it) lasts so little that (total / 400) ** 2 is 0
    if distance > 1e-3:
        h = total / 400
        samples = [profile.position_mm(i * h) for i in range(401)]
        for before, now, after in zip(samples, samples[1:], samples[2:], strict=False):
            assert abs(now - before) / h <= speed * (1 + 1e-6) + 1e-6
            assert abs(after - 2 * now + before) / (h * h) <= accel * (1 + 1e-6) + 1e-3
        direction = math.copysign(1.0, end - start)
        assert all(direction * (b - a) >= -1e-9 for a, b in itertools.pairwise(samples))


@given(
    start=st.tuples(positions, st.floats(0, 22_800), st.floats(200, 2000)),
    end=st.tuples(positions, st.floats(0, 22_800), st.floats(200, 2000)),
)
def test_a_crane_move_hoists_first_then_travels_then_lowers(
    start: tuple[float, float, float], end: tuple[float, float, float]
) -> None:
    move = CraneMove(start, end, 1800.0, CRANE)
    lift, travel = move.lift.duration_s, move.travel_s
    assert move.at(0.0) == pytest.approx(start)
    assert move.at(move.duration_s) == pytest.approx(end)
    if (start[0], start[1]) != (end[0], end[1]):
        assert move.at(lift / 2)[:2] == (start[0], start[1])
        assert move.at(lift + travel / 2)[2] == pytest.approx(1800.0)
        assert move.at(lift + travel + move.lower.duration_s / 2)[:2] == pytest.approx(end[:2])
    h = max(move.duration_s / 500, 1e-3)
    samples = [move.at(i * h) for i in range(int(move.duration_s / h) + 2)]
    for axis, limits in enumerate((BRIDGE, TROLLEY, HOIST)):
        for before, now in itertools.pairwise(samples):
            assert abs(now[axis] - before[axis]) <= limits.max_speed_mm_s * h * (1 + 1e-6) + 1e-6


def test_a_long_bridge_travel_registers_as_motion_but_the_trolley_alone_never_does() -> None:
    theta = 800.0
    bridge = CraneMove((5000, 8000, 1800), (25_000, 8000, 1800), 1800, CRANE)
    trolley = CraneMove((5000, 8000, 1800), (5000, 20_000, 1800), 1800, CRANE)
    assert max_step_displacement_mm(bridge, 1.0) > theta
    assert max_step_displacement_mm(trolley, 1.0) <= TROLLEY.max_speed_mm_s < theta


def test_limits_must_be_positive() -> None:
    with pytest.raises(ValueError, match="positive"):
        AxisLimits(0, 100)
