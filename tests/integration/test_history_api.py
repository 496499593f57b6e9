"""The event log's filters and cursors, a workpiece's history and a crane's trajectory, on
both engines, as a supervisor's browser asks for them.

The log is a known shift: WP1 registered in furnace-1, taken to the forging station by
crane-1, back to furnace-1 later, with crane-1's telemetry at 1 Hz while it carries it, and
crane-2 reporting stops that handle nothing.
"""

from __future__ import annotations

from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient

from backend.api.app import create_app
from backend.domain.events import ActivityObserved, CranePosition, Fact, WorkpieceRegistered
from backend.domain.timestamps import format_time
from backend.sites import default_site
from backend.store.base import EventStore
from backend.store.users import open_user_registry
from tests.support.accounts import FAST_ARGON2, PASSWORD, sign_in
from tests.support.databases import sqlite_only
from tests.support.live_backend import wait_until

SITE = default_site()
T0 = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)
FURNACE_1 = (6_000.0, 20_000.0)
FORGING = (62_000.0, 17_000.0)


def at(seconds: float) -> datetime:
    return T0 + timedelta(seconds=seconds)


def observed(seconds: float, activity: str, where: tuple[float, float], crane: str) -> Fact:
    return ActivityObserved.model_validate(
        {
            "time": format_time(at(seconds)),
            "crane": crane,
            "activity": activity,
            "x": where[0],
            "y": where[1],
            "z": 0.0,
        }
    )


SHIFT: list[Fact] = [
    WorkpieceRegistered(time=at(0), workpiece="WP1", x=FURNACE_1[0], y=FURNACE_1[1]),
    observed(30, "none", FORGING, "crane-2"),
    observed(60, "grasp", FURNACE_1, "crane-1"),
    observed(90, "none", FORGING, "crane-2"),
    observed(120, "release", FORGING, "crane-1"),
    observed(200, "none", FORGING, "crane-2"),
    observed(300, "grasp", FORGING, "crane-1"),
    observed(360, "release", FURNACE_1, "crane-1"),
]
"""Positions 1..8; WP1 rests in furnace-1 60 s, at the forging station 180 s, then again."""


def carrying(
    start_s: int, end_s: int, source: tuple[float, float], target: tuple[float, float]
) -> list[CranePosition]:
    """crane-1's telemetry at 1 Hz along a straight line from ``source`` to ``target``."""
    span = end_s - start_s
    return [
        CranePosition(
            time=at(second),
            crane="crane-1",
            x=source[0] + (target[0] - source[0]) * (second - start_s) / span,
            y=source[1] + (target[1] - source[1]) * (second - start_s) / span,
            z=3_000.0,
            quality="multi_view",
        )
        for second in range(start_s, end_s + 1)
    ]


@pytest.fixture
def client(store: EventStore, database_url: str) -> Iterator[TestClient]:
    store.append(SHIFT)
    store.append_positions(carrying(60, 120, FURNACE_1, FORGING))
    store.append_positions(carrying(300, 360, FORGING, FURNACE_1))
    with open_user_registry(database_url, hasher=FAST_ARGON2) as users:
        users.add("supervisor", "viewer", PASSWORD)
        app = create_app(store, SITE, snapshot_every=3, users=users)
        with TestClient(app) as client:
            sign_in(client, "supervisor")
            wait_until(
                lambda: client.get("/api/health").json()["folded"] == store.head(),
                "the projection folded the shift",
                deadline_s=10,
            )
            yield client


def pages(client: TestClient, params: dict[str, Any], between: Any = None) -> list[dict[str, Any]]:
    """Every item of every page, following ``next`` until it is null."""
    seen: list[dict[str, Any]] = []
    cursor = None
    while True:
        query = dict(params) if cursor is None else {**params, "cursor": cursor}
        page = client.get("/api/events", params=query)
        assert page.status_code == 200, page.text
        body = page.json()
        seen.extend(body["events"])
        if between is not None:
            between()
        cursor = body["next"]
        if cursor is None:
            return seen


def test_each_logged_fact_comes_with_the_events_it_derives(client: TestClient) -> None:
    items = client.get("/api/events").json()["events"]

    assert [item["position"] for item in items] == list(range(1, len(SHIFT) + 1))
    derived = [[event["type"] for event in item["derived"]] for item in items]
    assert derived == [
        ["Incoming"],
        ["None"],
        ["Grasp"],
        ["None"],
        ["Release"],
        ["None"],
        ["Grasp"],
        ["Release"],
    ]
    assert items[2]["derived"][0]["workpiece"] == "WP1"


@pytest.mark.parametrize(
    ("params", "positions"),
    [
        ({"type": "Grasp"}, [3, 7]),
        ({"type": ["Grasp", "Incoming"]}, [1, 3, 7]),
        ({"type": "WorkpieceRegistered"}, [1]),
        ({"crane": "crane-2"}, [2, 4, 6]),
        ({"workpiece": "WP1"}, [1, 3, 5, 7, 8]),
        ({"workpiece": "WP1", "type": "Release"}, [5, 8]),
        ({"since": format_time(at(90)), "until": format_time(at(300))}, [4, 5, 6, 7]),
        ({"workpiece": "WP-unknown"}, []),
    ],
    ids=["derived", "two-types", "fact-type", "crane", "workpiece", "both", "time", "none"],
)
def test_the_log_filters_by_type_crane_workpiece_and_time(
    client: TestClient, params: dict[str, Any], positions: list[int]
) -> None:
    seen = pages(client, {**params, "limit": 2})

    assert [item["position"] for item in seen] == positions


def test_pages_cover_the_log_exactly_once_while_it_grows(
    client: TestClient, store: EventStore
) -> None:
    appended = iter(range(100))

    def append_one() -> None:
        number = next(appended)
        if number < 3:  # after each of the first three pages
            store.append([observed(400 + number, "none", FORGING, "crane-2")])

    seen = pages(client, {"limit": 3}, between=append_one)

    assert [item["position"] for item in seen] == list(range(1, len(SHIFT) + 4))
    assert store.head() == len(SHIFT) + 3


def test_the_old_after_parameter_still_pages(client: TestClient) -> None:
    page = client.get("/api/events", params={"after": 5, "limit": 2}).json()

    assert [item["position"] for item in page["events"]] == [6, 7]
    assert page["next_after"] == 7
    assert page["next"] is not None


@pytest.mark.parametrize(
    ("params", "field"),
    [
        ({"cursor": "not-a-cursor"}, "cursor"),
        ({"since": format_time(at(60)), "until": format_time(at(30))}, "until"),
        ({"since": "2024-10-01T06:00:00"}, "since"),
        ({"type": "Teleport"}, "type"),
        ({"crane": "crane 9"}, "crane"),
        ({"cursor": "x", "after": 1}, "cursor"),
    ],
    ids=[
        "bad-cursor",
        "until-before-since",
        "naive-time",
        "unknown-type",
        "malformed-crane",
        "both",
    ],
)
@sqlite_only
def test_bad_log_requests_are_refused_naming_the_parameter(
    client: TestClient, params: dict[str, Any], field: str
) -> None:
    answer = client.get("/api/events", params=params)

    assert answer.status_code == 422, answer.text
    assert field in answer.text


@sqlite_only
def test_the_log_of_a_crane_the_site_lacks_is_404(client: TestClient) -> None:
    answer = client.get("/api/events", params={"crane": "crane-9"})

    assert answer.status_code == 404, answer.text
    assert "no crane 'crane-9'" in answer.text


@sqlite_only
def test_a_cursor_only_continues_the_filters_it_was_issued_for(client: TestClient) -> None:
    first = client.get("/api/events", params={"type": "Grasp", "limit": 1}).json()

    answer = client.get("/api/events", params={"type": "Release", "cursor": first["next"]})

    assert answer.status_code == 422
    assert "other filters" in answer.text


def test_a_workpiece_history_says_where_it_rested_and_how_long(client: TestClient) -> None:
    history = client.get("/api/workpieces/WP1/history").json()

    assert [item["position"] for item in history["events"]] == [1, 3, 5, 7, 8]
    rests = [(r["region"], r["from"], r["to"], r["duration_s"]) for r in history["residences"]]
    assert rests == [
        ("furnace-1", format_time(at(0)), format_time(at(60)), 60.0),
        ("forging", format_time(at(120)), format_time(at(300)), 180.0),
        ("furnace-1", format_time(at(360)), None, None),
    ]
    assert (history["current"]["state"], history["current"]["region"]) == ("Placed", "furnace-1")


def test_a_workpiece_history_has_its_trajectory_while_carried(client: TestClient) -> None:
    history = client.get("/api/workpieces/WP1/history", params={"max_points": 7}).json()

    first, second = history["carries"]
    assert (first["crane"], first["from"], first["to"]) == (
        "crane-1",
        format_time(at(60)),
        format_time(at(120)),
    )
    assert first["total_points"] == 61
    track = first["trajectory"]
    assert len(track) == 7
    assert (track[0]["x"], track[0]["y"]) == FURNACE_1
    assert (track[-1]["x"], track[-1]["y"], track[-1]["region"]) == (*FORGING, "forging")
    assert second["total_points"] == 61


def test_a_crane_trajectory_is_downsampled_to_max_points(client: TestClient) -> None:
    answer = client.get(
        "/api/cranes/crane-1/trajectory",
        params={"since": format_time(at(60)), "until": format_time(at(120)), "max_points": 5},
    ).json()

    assert answer["total_points"] == 61
    assert [p["time"] for p in answer["points"]] == [
        format_time(at(seconds)) for seconds in (60, 75, 90, 105, 120)
    ]
    assert {p["quality"] for p in answer["points"]} == {"multi_view"}


def test_a_crane_trajectory_defaults_to_the_hour_before_its_newest_position(
    client: TestClient,
) -> None:
    answer = client.get("/api/cranes/crane-1/trajectory").json()

    assert answer["until"] is None
    assert answer["since"] == format_time(at(360) - timedelta(hours=1))
    assert answer["total_points"] == 122


@sqlite_only
@pytest.mark.parametrize(
    ("path", "named"),
    [
        ("/api/workpieces/WP-404/history", "WP-404"),
        ("/api/cranes/crane-9/trajectory", "crane-9"),
    ],
    ids=["workpiece", "crane"],
)
def test_an_unknown_id_is_404_naming_it(client: TestClient, path: str, named: str) -> None:
    answer = client.get(path)

    assert answer.status_code == 404
    assert named in answer.json()["detail"]


@sqlite_only
def test_a_trajectory_range_that_ends_before_it_starts_is_refused(client: TestClient) -> None:
    answer = client.get(
        "/api/cranes/crane-1/trajectory",
        params={"since": format_time(at(120)), "until": format_time(at(60))},
    )

    assert answer.status_code == 422
    assert "until" in answer.text
