"""Activity decisions at inference (``workers.activity``): view fusion and t_act."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import numpy as np
import pytest

from backend.domain.events import CranePosition
from workers.activity import fuse, representative_time

T0 = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)


def fix(second: int, z: float, x: float = 20_000.0, y: float = 8_000.0) -> CranePosition:
    return CranePosition(time=T0 + timedelta(seconds=second), crane="crane-1", x=x, y=y, z=z)


def grasp_trajectory(top_wait_s: int = 9, bottom_wait_s: int = 7) -> list[CranePosition]:
    """A crane standing at travel height, lowering 1.5 m, waiting, lifting, waiting again."""
    fixes, second = [], 0
    for _ in range(top_wait_s):
        fixes.append(fix(second, 1800.0))
        second += 1
    for k in range(1, 11):
        fixes.append(fix(second, 1800.0 - 150.0 * k))
        second += 1
    bottom_start = second
    for _ in range(bottom_wait_s):
        fixes.append(fix(second, 300.0))
        second += 1
    for k in range(1, 11):
        fixes.append(fix(second, 300.0 + 150.0 * k))
        second += 1
    for _ in range(top_wait_s):
        fixes.append(fix(second, 1800.0))
        second += 1
    assert bottom_start == top_wait_s + 10
    return fixes


def test_t_act_ends_the_wait_at_the_bottom_of_the_hoist_not_at_the_top() -> None:
    fixes = grasp_trajectory()
    t_act = representative_time(fixes)
    bottom = [f.time for f in fixes if f.z == 300.0]
    # the first fix on the way back up is still within the bottom band (150 mm up)
    assert bottom[-1] <= t_act <= bottom[-1] + timedelta(seconds=2)


def test_t_act_is_the_end_of_the_wait_the_density_peaks_in_not_of_a_stray_low_fix() -> None:
    fixes = grasp_trajectory()
    stray = [*fixes[:3], fix(3, 300.0, x=20_400.0), *fixes[4:]]  # one fix at the top read low
    t_act = representative_time(stray)
    bottom = [f.time for f in fixes if f.z == 300.0]
    assert bottom[-1] <= t_act <= bottom[-1] + timedelta(seconds=2)


def test_t_act_survives_noise_in_the_fixes() -> None:
    rng = np.random.default_rng(3)
    fixes = [
        fix(int((f.time - T0).total_seconds()), f.z + rng.normal(0, 140), f.x + rng.normal(0, 150))
        for f in grasp_trajectory()
    ]
    bottom = [f.time for f in grasp_trajectory() if f.z == 300.0]
    t_act = representative_time(fixes)
    assert bottom[-1] - timedelta(seconds=2) <= t_act <= bottom[-1] + timedelta(seconds=3)


def test_a_crane_whose_hoist_never_moves_has_its_t_act_at_the_end_of_its_wait() -> None:
    fixes = [fix(s, 1800.0) for s in range(5)]
    assert representative_time(fixes) == fixes[-1].time


def test_t_act_of_no_fixes_is_an_error() -> None:
    with pytest.raises(ValueError, match="without fixes"):
        representative_time([])


def test_views_fuse_by_mean_probability_so_a_confident_close_view_decides() -> None:
    far_unsure = [0.30, 0.30, 0.40]
    close_sure = [0.95, 0.03, 0.02]
    decision = fuse(np.array([far_unsure, close_sure]))
    assert decision.activity == "grasp"
    assert decision.confidence == pytest.approx(0.625)
    assert decision.views[0]["none"] == pytest.approx(0.40)
    assert sum(decision.probabilities.values()) == pytest.approx(1.0)
