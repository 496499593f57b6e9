"""SQLite and PostgreSQL hold the same log for the same appends, and fold to the same state."""

from __future__ import annotations

from pathlib import Path

from backend.domain.events import CraneFailed, CraneRecovered, Fact
from backend.domain.projection import canonical_order, fold, state_hash
from backend.sites import default_site
from backend.store import EventStore, open_store
from backend.store.migrate import upgrade
from tests.integration.store.builders import START, at, dispatched, observed, registered
from tests.integration.store.conftest import SteppingClock
from tests.integration.store.raw import raw_database

YARD_X, FURNACE, EXIT = 20_000.0, (5_000.0, 20_000.0), (62_000.0, 2_000.0)


def a_short_shift() -> list[Fact]:
    """Handling, a dispatch through the exit, a failed grasp and its recovery, in arrival order:
    perception reports seconds late, so the log's order is not the floor's order."""
    return [
        registered("WP1", 0, x=YARD_X),
        registered("WP2", 1, x=30_000.0),
        observed(30, "crane-1", "grasp", x=YARD_X),
        observed(20, "crane-1", "none", x=15_000.0),
        observed(40, "crane-2", "grasp", x=30_000.0),
        observed(90, "crane-1", "release").model_copy(update={"x": FURNACE[0], "y": FURNACE[1]}),
        observed(95, "crane-2", "release").model_copy(update={"x": EXIT[0], "y": EXIT[1]}),
        observed(120, "crane-1", "grasp", x=40_000.0),  # nothing there: Fail
        CraneRecovered(time=at(180), crane="crane-1", to="idle", by="op-1", reason="no piece"),
        registered("WP3", 200),
        CraneFailed(time=at(210), crane="crane-2", reason="maintenance", by="op-2"),
        dispatched("WP3", 260),
        CraneRecovered(time=at(300), crane="crane-2", to="idle", by="op-2"),
    ]


def load(url: str) -> EventStore:
    upgrade(url)
    store = open_store(url, clock=SteppingClock(START))
    facts = a_short_shift()
    store.append(facts[:4])
    for fact in facts[4:7]:
        store.append([fact])
    store.append(facts[7:])
    store.append(facts[2:5])  # a resend: changes nothing
    return store


def test_both_engines_store_the_same_rows_and_fold_to_the_same_state(
    tmp_path: Path, postgres_url: str
) -> None:
    site = default_site()
    urls = {"sqlite": f"sqlite:///{tmp_path}/events.db", "postgres": postgres_url}
    stores = {name: load(url) for name, url in urls.items()}
    try:
        rows = {}
        hashes = {}
        for name, store in stores.items():
            database = raw_database(urls[name])
            rows[name] = database.events()
            database.close()
            hashes[name] = state_hash(fold(store.read_between(None, None), site).state, site)
        in_memory = state_hash(fold(canonical_order(a_short_shift()), site).state, site)
    finally:
        for store in stores.values():
            store.close()

    assert len(rows["sqlite"]) == 13
    assert rows["sqlite"] == rows["postgres"]
    assert hashes["sqlite"] == hashes["postgres"] == in_memory
