"""Deterministic event ids: the same observation gets the same id however often it is made.

``keyed_event_id`` (backend/domain/events.py) keys an id by (site, subject, fact type, time);
``with_keyed_id`` (workers/emit.py) stamps it on a fact. Facts without an id are keyed by their
whole content instead (``event_id``).
"""

from __future__ import annotations

import uuid
from datetime import UTC, datetime, timedelta, timezone

import pytest

from backend.domain.events import (
    ActivityObserved,
    CranePosition,
    WorkpieceRegistered,
    keyed_event_id,
)
from backend.domain.timestamps import NaiveTimeError
from workers.emit import with_keyed_id

T = datetime(2024, 10, 1, 6, 12, 3, 250_000, tzinfo=UTC)
SITE = "paper-shop"


def observed(confidence: float = 0.9, x: float = 12_345.0) -> ActivityObserved:
    return ActivityObserved(
        time=T, crane="crane-1", activity="grasp", x=x, y=6_789.0, z=0.0, confidence=confidence
    )


def test_the_same_key_gives_the_same_id_a_uuid() -> None:
    first = keyed_event_id(SITE, "crane-1", "ActivityObserved", T)

    assert keyed_event_id(SITE, "crane-1", "ActivityObserved", T) == first
    assert uuid.UUID(first).version == 5


def test_the_instant_counts_not_how_it_is_written() -> None:
    in_cest = T.astimezone(timezone(timedelta(hours=2)))
    within_the_millisecond = T + timedelta(microseconds=999)

    assert keyed_event_id(SITE, "crane-1", "ActivityObserved", in_cest) == keyed_event_id(
        SITE, "crane-1", "ActivityObserved", T
    )
    assert keyed_event_id(
        SITE, "crane-1", "ActivityObserved", within_the_millisecond
    ) == keyed_event_id(SITE, "crane-1", "ActivityObserved", T)


@pytest.mark.parametrize(
    ("site", "subject", "kind", "time"),
    [
        ("other-shop", "crane-1", "ActivityObserved", T),
        (SITE, "crane-2", "ActivityObserved", T),
        (SITE, "crane-1", "CraneFailed", T),
        (SITE, "crane-1", "ActivityObserved", T + timedelta(milliseconds=1)),
    ],
)
def test_every_part_of_the_key_tells_observations_apart(
    site: str, subject: str, kind: str, time: datetime
) -> None:
    assert keyed_event_id(site, subject, kind, time) != keyed_event_id(
        SITE, "crane-1", "ActivityObserved", T
    )


def test_a_time_without_an_offset_is_refused() -> None:
    with pytest.raises(NaiveTimeError):
        keyed_event_id(SITE, "crane-1", "ActivityObserved", T.replace(tzinfo=None))


def test_a_keyed_id_never_coincides_with_a_content_id() -> None:
    fact = observed()

    assert with_keyed_id(fact, SITE).event_id != fact.event_id


def test_perception_run_twice_names_the_same_primitive_the_same_way() -> None:
    first_run = with_keyed_id(observed(confidence=0.91, x=12_345.0), SITE)
    second_run = with_keyed_id(observed(confidence=0.90, x=12_345.4), SITE)

    # Same id, other content: the store keeps the first and refuses the second (409), rather
    # than logging one grasp twice as content-derived ids would.
    assert first_run.event_id == second_run.event_id
    assert first_run != second_run
    assert observed(0.91).event_id != observed(0.90).event_id


def test_a_fact_is_keyed_by_its_crane_or_else_its_workpiece() -> None:
    registered = WorkpieceRegistered(time=T, workpiece="WP11", x=1.0, y=2.0)
    position = CranePosition(time=T, crane="crane-2", x=1.0, y=2.0, z=3.0)

    assert with_keyed_id(registered, SITE).id == keyed_event_id(
        SITE, "WP11", "WorkpieceRegistered", T
    )
    assert with_keyed_id(position, SITE).id == keyed_event_id(SITE, "crane-2", "CranePosition", T)


def test_a_fact_that_has_an_id_keeps_it() -> None:
    fact = observed().model_copy(update={"id": "mes-4711"})

    assert with_keyed_id(fact, SITE) is fact
