"""The embedded pipeline's load is the store's (``workers.loads.StoreLoads``), on a real event
store of each engine and the backend's live projection of it, an operator's correction
included."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

from backend.domain.events import (
    Activity,
    ActivityObserved,
    CraneRecovered,
    WorkpieceRegistered,
)
from backend.projector import LiveProjector
from backend.sites import default_site
from backend.store.base import EventStore
from workers.loads import StoreLoads

SITE = default_site()
START = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)
YARD = (20_000.0, 8_000.0)


def at(seconds: float) -> datetime:
    return START + timedelta(seconds=seconds)


def observe(seconds: float, activity: Activity, x: float, y: float) -> ActivityObserved:
    return ActivityObserved(time=at(seconds), crane="crane-1", activity=activity, x=x, y=y, z=300)


def test_the_store_tells_the_pipeline_what_a_crane_holds_and_an_operators_correction(
    store: EventStore,
) -> None:
    loads = StoreLoads(LiveProjector(store, SITE))
    store.append([WorkpieceRegistered(time=at(0), workpiece="WP1", x=YARD[0], y=YARD[1])])
    assert loads.holding("crane-1", at(1)) is False
    store.append([observe(10, "grasp", *YARD)])
    assert loads.holding("crane-1", at(11)) is True
    # a grasp while holding fails: the crane is in Error, and the store cannot tell
    store.append([observe(40, "grasp", 40_000.0, 15_000.0)])
    assert loads.holding("crane-1", at(41)) is None
    # the operator finds the crane empty: it put WP1 down unseen
    store.append([CraneRecovered(time=at(60), crane="crane-1", to="idle", x=30_000.0, y=8_000.0)])
    assert loads.holding("crane-1", at(61)) is False
