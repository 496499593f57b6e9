"""Event store figures: append rates, and folding a busy year read back from the store.

    .venv/bin/python bench/store.py [--facts N] [--pg-url URL] [--runs R]

For SQLite (a file in a temporary folder) and PostgreSQL (a scratch database created through
the admin URL, default ``$FORGETRACE_TEST_PG_URL``, dropped afterwards) it prints, as medians of
R runs (fresh databases for the append runs):

- appends per second, one fact per ``append`` call and in batches of 500;
- a synthetic year of a busy shop (``busy_year.py``, N facts, default 1 000 000) loaded in
  batches, then: reading it in fold order, folding it from the store (``Projection.apply`` on
  ``iter_between``, with a snapshot every ``--snapshot-every`` facts), and "state at t" around
  mid-year (nearest snapshot plus the tail read from the store), checked against a full fold.

The targets from issue 2 are printed beside the figures. The PostgreSQL test server runs with
fsync off: its figures are protocol and CPU cost, not disk cost.
"""

from __future__ import annotations

import argparse
import bisect
import gc
import os
import resource
import secrets
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from pathlib import Path

import sqlalchemy as sa
from busy_year import YEAR_START, busy_year
from sqlalchemy.pool import NullPool

from backend.domain.events import Fact
from backend.domain.fsm import ShopState
from backend.domain.projection import Projection, canonical_order, fold, state_hash
from backend.domain.site import Site
from backend.sites import default_site
from backend.store import EventStore, open_store

BATCH = 500
END_OF_YEAR = YEAR_START + timedelta(days=400)  # after every fact: the final state


@dataclass
class Figure:
    engine: str
    measure: str
    samples: list[float] = field(default_factory=list)
    unit: str = "/s"
    target: str = ""
    meets: Callable[[float], bool] | None = None

    @property
    def median(self) -> float:
        return statistics.median(self.samples)

    def line(self) -> str:
        shown = f"{self.median:,.0f} {self.unit}" if self.unit == "/s" else f"{self.median:.1f} ms"
        runs = ", ".join(f"{s:,.0f}" if self.unit == "/s" else f"{s:.1f}" for s in self.samples)
        verdict = ""
        if self.meets is not None:
            verdict = "ok" if self.meets(self.median) else "MISSED"
        return (
            f"{self.engine:<10} {self.measure:<34} {shown:>16}   {self.target:<14} {verdict:<6}"
            f"  runs: {runs}"
        )


# -- databases ------------------------------------------------------------------------


@contextmanager
def fresh_database(engine: str, pg_admin_url: str | None) -> Iterator[str]:
    """The URL of a new empty database of ``engine``, removed on exit."""
    if engine == "sqlite":
        with tempfile.TemporaryDirectory(prefix="forgetrace-bench-") as folder:
            yield f"sqlite:///{Path(folder) / 'events.db'}"
        return
    assert pg_admin_url is not None
    admin = sa.create_engine(pg_admin_url, poolclass=NullPool, isolation_level="AUTOCOMMIT")
    name = f"bench_{secrets.token_hex(6)}"
    try:
        with admin.connect() as connection:
            connection.execute(sa.text(f'CREATE DATABASE "{name}"'))
        yield admin.url.set(database=name).render_as_string(hide_password=False)
    finally:
        with admin.connect() as connection:
            connection.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


def timed(work: Callable[[], object]) -> float:
    started = time.perf_counter()
    work()
    return time.perf_counter() - started


def load(store: EventStore, facts: Sequence[Fact], batch: int = BATCH) -> None:
    for start in range(0, len(facts), batch):
        store.append(facts[start : start + batch])


# -- the measures -----------------------------------------------------------------------


def append_rates(
    engine: str, pg_url: str | None, facts: Sequence[Fact], runs: int, single: int, batched: int
) -> list[Figure]:
    one = Figure(engine, "append, one fact per call")
    many = Figure(
        engine,
        f"append, batches of {BATCH}",
        target=">= 5,000 /s" if engine == "postgres" else "",
        meets=(lambda v: v >= 5_000) if engine == "postgres" else None,
    )
    for _ in range(runs):
        with fresh_database(engine, pg_url) as url, open_store(url, migrate=True) as store:
            chosen = facts[:single]
            seconds = timed(lambda: [store.append([fact]) for fact in chosen])  # noqa: B023
            one.samples.append(single / seconds)
        with fresh_database(engine, pg_url) as url, open_store(url, migrate=True) as store:
            chosen = facts[:batched]
            seconds = timed(lambda: load(store, chosen))  # noqa: B023
            many.samples.append(batched / seconds)
    return [one, many]


def fold_from_store(store: EventStore, site: Site, snapshot_every: int) -> tuple[Projection, int]:
    projection = Projection(site, snapshot_every=snapshot_every)
    count = 0
    for entry in store.iter_between(None, None):
        projection.apply(entry.fact, entry.position)
        count += 1
    return projection, count


def state_at(store: EventStore, projection: Projection, at: datetime) -> tuple[ShopState, float]:
    """The nearest snapshot, then the facts after its (time, position) up to ``at``.

    Returns the state and the seconds spent reading the tail from the store."""
    started = time.perf_counter()
    _, key = projection.snapshot_at(at)
    start = key[0] if key is not None else None
    tail = [
        entry.fact
        for entry in store.iter_between(start, at)
        if key is None or (entry.fact.time, entry.position) > key
    ]
    reading_s = time.perf_counter() - started
    return projection.state_at(at, tail), reading_s


def year_figures(
    engine: str,
    pg_url: str | None,
    year: Sequence[Fact],
    site: Site,
    runs: int,
    snapshot_every: int,
) -> tuple[list[Figure], dict[datetime, str]]:
    count = len(year)
    loading = Figure(engine, f"load the year ({count:,} facts)")
    reading = Figure(engine, "read it in fold order")
    folding = Figure(engine, "fold it from the store (read + fold)")
    at_t = Figure(
        engine,
        f"state at t (snapshots every {snapshot_every:,})",
        unit="ms",
        target="< 200 ms",
        meets=lambda v: v < 200,
    )
    tail = Figure(engine, "  of which reading the tail", unit="ms")
    # Instants spread over two months around mid-year, so that their distances from the
    # snapshot before them (the tail to fold) are sampled evenly, not all alike.
    count_at = max(7, 3 * runs)
    instants = [
        YEAR_START + timedelta(days=150 + 60 * i / (count_at - 1), minutes=37 * i)
        for i in range(count_at)
    ]
    hashes: dict[datetime, str] = {}
    with fresh_database(engine, pg_url) as url, open_store(url, migrate=True) as store:
        loading.samples.append(count / timed(lambda: load(store, year)))
        projection: Projection | None = None
        for _ in range(runs):
            reading.samples.append(
                count / timed(lambda: sum(1 for _ in store.iter_between(None, None)))
            )
            started = time.perf_counter()
            projection, folded = fold_from_store(store, site, snapshot_every)
            folding.samples.append(folded / (time.perf_counter() - started))
        assert projection is not None
        hashes[END_OF_YEAR] = state_hash(projection.state, site)
        for at in instants:
            started = time.perf_counter()
            state, reading_s = state_at(store, projection, at)
            at_t.samples.append((time.perf_counter() - started) * 1000.0)
            tail.samples.append(reading_s * 1000.0)
            hashes[at] = state_hash(state, site)
    return [loading, reading, folding, at_t, tail], hashes


def in_memory_fold(year: Sequence[Fact], site: Site, runs: int) -> tuple[list[Figure], list[Fact]]:
    """The fold alone, as a rebuild does it (state only) and with every derived event built."""
    ordered = canonical_order(year)  # stable: ties keep log order, as (time, position) does
    state_only = Figure(
        "memory",
        "fold, state only (no store)",
        target=">= 100,000 /s",
        meets=lambda v: v >= 100_000,
    )
    derived = Figure("memory", "fold, with derived events (no store)")
    for _ in range(runs):
        state_only.samples.append(len(ordered) / timed(lambda: fold(ordered, site, derive=False)))
        derived.samples.append(len(ordered) / timed(lambda: fold(ordered, site)))
    return [state_only, derived], ordered


def hashes_at(
    ordered: Sequence[Fact], site: Site, instants: Iterable[datetime]
) -> dict[datetime, str]:
    """The state hash at each instant, from one pass over facts in canonical order."""
    times = [fact.time for fact in ordered]
    state = ShopState.initial(site)
    done = 0
    hashes = {}
    for at in sorted(instants):
        upto = bisect.bisect_right(times, at)
        state = fold(ordered[done:upto], site, initial=state).state
        done = upto
        hashes[at] = state_hash(state, site)
    return hashes


# -- the program ------------------------------------------------------------------------


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--facts", type=int, default=1_000_000, help="facts in the busy year")
    parser.add_argument("--pg-url", default=os.environ.get("FORGETRACE_TEST_PG_URL"))
    parser.add_argument("--runs", type=int, default=3, help="runs per figure (median shown)")
    parser.add_argument("--single", type=int, default=2_000, help="one-fact appends per run")
    parser.add_argument("--batched", type=int, default=50_000, help="facts appended in batches")
    parser.add_argument(
        "--snapshot-every", type=int, default=1_000, help="facts between projection snapshots"
    )
    args = parser.parse_args(argv)
    engines = ["sqlite"] + (["postgres"] if args.pg_url else [])
    if not args.pg_url:
        print("no --pg-url (or FORGETRACE_TEST_PG_URL): PostgreSQL is left out", file=sys.stderr)

    site = default_site()
    started = time.perf_counter()
    year = busy_year(site, args.facts)
    # The generated facts stay in memory for the whole run; keep the garbage collector from
    # scanning them again and again, which a store-fed fold in production does not pay.
    gc.freeze()
    print(
        f"generated {len(year):,} facts of one busy year in {time.perf_counter() - started:.1f} s "
        f"({year[0].time:%Y-%m-%d} to {year[-1].time:%Y-%m-%d})",
        flush=True,
    )
    figures: list[Figure] = []
    memory, ordered = in_memory_fold(year, site, args.runs)
    figures.extend(memory)
    hashes_by_engine = {}
    for engine in engines:
        print(f"measuring {engine}...", flush=True)
        figures.extend(
            append_rates(engine, args.pg_url, year, args.runs, args.single, args.batched)
        )
        year_part, hashes = year_figures(
            engine, args.pg_url, year, site, args.runs, args.snapshot_every
        )
        figures.extend(year_part)
        hashes_by_engine[engine] = hashes
    expected = hashes_at(ordered, site, next(iter(hashes_by_engine.values())))

    print()
    print(f"{'engine':<10} {'measure':<34} {'median':>16}   {'target':<14}")
    for figure in figures:
        print(figure.line())
    print()
    for engine, hashes in hashes_by_engine.items():
        same = all(hashes[at] == expected[at] for at in hashes)
        print(
            f"{engine}: states from the store equal a full in-memory fold at "
            f"{len(hashes)} instants: {'yes' if same else 'NO'}"
        )
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak memory of this process: {peak_mib:,.0f} MiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
