"""Where a true event happened, as ``forgetrace sim evaluate`` splits the crane EDA by place."""

from __future__ import annotations

from datetime import UTC, datetime

import pytest

from backend.cli.sim_evaluate import UNPLACED, place_name
from backend.domain.events import DerivedEvent
from backend.sites import default_site

AT = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)


def release_at(x: float | None, y: float | None) -> DerivedEvent:
    return DerivedEvent(type="Release", time=AT, crane="crane-1", workpiece="WP11", x=x, y=y)


@pytest.mark.parametrize(
    ("x", "y", "place"),
    [
        (5000.0, 19500.0, "furnace-1"),  # inside the furnace, not the yard around it
        (60000.0, 17100.0, "forging"),
        (31000.0, 4000.0, "yard"),
        (-5000.0, 4000.0, UNPLACED),  # off the floorplan
        (None, None, UNPLACED),
    ],
)
def test_an_event_is_placed_in_the_smallest_region_that_holds_it(
    x: float | None, y: float | None, place: str
) -> None:
    assert place_name(default_site(), release_at(x, y)) == place
