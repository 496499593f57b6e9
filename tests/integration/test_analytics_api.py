"""The analytics and export routes over a real store (SQLite): what a manager downloads.

A morning of the paper's shop is seeded: WP1 rests in the yard, crane-1 carries it to the
forging station; crane-2 fails and is recovered. The server's clock stands at 08:00 UTC.
"""

from __future__ import annotations

import csv
import io
import zipfile
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta

import openpyxl
import pytest
from fastapi.testclient import TestClient
from pydantic import SecretStr
from pypdf import PdfReader

from backend.api.app import create_app
from backend.domain.events import (
    ActivityObserved,
    CranePosition,
    CraneRecovered,
    Fact,
    WorkpieceRegistered,
)
from backend.domain.site import Site
from backend.sites import default_site
from backend.store import EventStore
from backend.store.tokens import open_token_registry
from backend.store.users import open_user_registry
from tests.support.accounts import FAST_ARGON2, PASSWORD, ShopClock, sign_in
from tests.support.databases import sqlite_only

T0 = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)
NOW = T0 + timedelta(hours=2)
CREDENTIAL = "hunter2-camera-secret"
WINDOW = {"since": "2024-10-01T06:00:00Z", "until": "2024-10-01T07:00:00Z"}

pytestmark = sqlite_only


def at(seconds: float) -> datetime:
    return T0 + timedelta(seconds=seconds)


def site_with_camera_credentials() -> Site:
    site = default_site()
    cameras = tuple(
        camera.model_copy(
            update={"source": SecretStr(f"rtsp://admin:{CREDENTIAL}@10.0.0.{n}/stream")}
        )
        for n, camera in enumerate(site.cameras, start=1)
    )
    return site.model_copy(update={"cameras": cameras})


def seeds() -> list[Fact]:
    return [
        WorkpieceRegistered(time=at(0), workpiece="WP1", x=20_000.0, y=8_000.0),
        ActivityObserved(
            time=at(600), crane="crane-1", activity="grasp", x=20_000.0, y=8_000.0, z=0.0
        ),
        ActivityObserved(
            time=at(720), crane="crane-1", activity="release", x=62_000.0, y=17_000.0, z=0.0
        ),
        ActivityObserved(time=at(900), crane="crane-2", activity="grasp", x=5e3, y=5e3, z=0.0),
        CraneRecovered(time=at(960), crane="crane-2", to="idle", reason="nothing there"),
    ]


@pytest.fixture
def client(store: EventStore, database_url: str) -> Iterator[tuple[TestClient, str]]:
    store.append(seeds())
    # crane-1 runs empty for 5 s after the release
    store.append_positions(
        [
            CranePosition(time=at(800 + s), crane="crane-1", x=62_000.0 - 1_000 * s, y=8e3, z=0.0)
            for s in range(6)
        ]
    )
    with (
        open_user_registry(database_url, hasher=FAST_ARGON2) as users,
        open_token_registry(database_url) as tokens,
    ):
        users.add("mona", "manager", PASSWORD)
        users.add("vera", "viewer", PASSWORD)
        secret = tokens.create("nightly-report", ["export"]).secret
        app = create_app(
            store, site_with_camera_credentials(), users=users, tokens=tokens, clock=ShopClock(NOW)
        )
        with TestClient(app) as test_client:
            yield test_client, secret


def test_residences_give_the_gantt_rows_with_an_open_interval(
    client: tuple[TestClient, str],
) -> None:
    http, _ = client
    sign_in(http, "vera")

    answer = http.get("/api/analytics/residences", params=WINDOW)

    assert answer.status_code == 200, answer.text
    body = answer.json()
    assert body["workpieces"] == ["WP1"]
    assert [
        (r["region"], r["start"], r["end"], r["duration_s"], r["resting"])
        for r in body["residences"]
    ] == [
        ("yard", "2024-10-01T06:00:00.000Z", "2024-10-01T06:10:00.000Z", 600.0, False),
        ("forging", "2024-10-01T06:12:00.000Z", None, 2880.0, True),
    ]
    assert [(t["from_region"], t["to_region"], t["duration_s"]) for t in body["transits"]] == [
        ("yard", "forging", 120.0)
    ]


def test_a_window_that_starts_after_a_residence_began_keeps_its_true_start(
    client: tuple[TestClient, str],
) -> None:
    http, _ = client
    sign_in(http, "vera")

    answer = http.get(
        "/api/analytics/residences",
        params={"since": "2024-10-01T06:30:00Z", "until": "2024-10-01T07:00:00Z"},
    )

    (forging,) = answer.json()["residences"]
    assert (forging["start"], forging["in_range_s"]) == ("2024-10-01T06:12:00.000Z", 1800.0)


def test_utilization_over_the_range_and_by_shift(client: tuple[TestClient, str]) -> None:
    http, _ = client
    sign_in(http, "vera")

    whole = http.get("/api/analytics/utilization", params=WINDOW).json()
    by_shift = http.get(
        "/api/analytics/utilization",
        params={**WINDOW, "by": "shift", "shifts": "a=06:00,b=06:30", "tz": "UTC"},
    ).json()

    crane_1, crane_2 = whole["totals"]
    assert (crane_1["name"], crane_1["operations"], crane_1["holding_s"]) == ("Crane 1", 2, 120.0)
    assert (crane_1["moving_empty_s"], crane_1["busy_s"]) == (5.0, 125.0)
    assert (crane_2["fails"], crane_2["recoveries"], crane_2["error_s"]) == (1, 1, 60.0)
    assert [p["label"] for p in by_shift["periods"]] == ["2024-10-01 a", "2024-10-01 b"]
    assert [p["cranes"][0]["operations"] for p in by_shift["periods"]] == [2, 0]
    assert by_shift["shifts"] == [{"name": "a", "start": "06:00"}, {"name": "b", "start": "06:30"}]


def test_by_default_shifts_and_days_are_the_sites_own(store: EventStore, database_url: str) -> None:
    store.append(seeds())
    site = default_site().model_copy(
        update={"time_zone": "Asia/Seoul", "shifts": "day=15:00,night=15:30"}
    )
    with open_user_registry(database_url, hasher=FAST_ARGON2) as users:
        users.add("vera", "viewer", PASSWORD)
        app = create_app(store, site, users=users, clock=ShopClock(NOW))
        with TestClient(app) as http:
            sign_in(http, "vera")
            # 06:00-07:00 UTC is 15:00-16:00 in Seoul: the site's two shifts, no query needed
            by_shift = http.get("/api/analytics/utilization", params={**WINDOW, "by": "shift"})
            by_day = http.get("/api/analytics/utilization", params={**WINDOW, "by": "day"})
            asked_utc = http.get(
                "/api/analytics/utilization", params={**WINDOW, "by": "shift", "tz": "UTC"}
            )

    assert by_shift.status_code == 200, by_shift.text
    assert by_shift.json()["tz"] == "Asia/Seoul"
    assert [p["label"] for p in by_shift.json()["periods"]] == [
        "2024-10-01 day",
        "2024-10-01 night",
    ]
    assert [p["cranes"][0]["operations"] for p in by_shift.json()["periods"]] == [2, 0]
    assert [p["label"] for p in by_day.json()["periods"]] == ["2024-10-01"]
    # a request's own zone still wins: 06:00 UTC is before both shifts start on the UTC clock
    assert asked_utc.json()["tz"] == "UTC"
    assert [p["label"] for p in asked_utc.json()["periods"]] == ["2024-09-30 night"]


def test_until_is_never_later_than_now(client: tuple[TestClient, str]) -> None:
    http, _ = client
    sign_in(http, "vera")

    body = http.get(
        "/api/analytics/utilization",
        params={"since": "2024-10-01T06:00:00Z", "until": "2030-01-01T00:00:00Z"},
    ).json()

    assert body["until"] == "2024-10-01T08:00:00.000Z"


@pytest.mark.parametrize(
    ("params", "field"),
    [
        ({"since": "2024-10-01T07:00:00Z", "until": "2024-10-01T06:00:00Z"}, "since"),
        ({"since": "2024-10-01T06:00:00"}, "since"),
        ({"since": "2024-01-01T00:00:00Z"}, "since"),
        ({"by": "shift", "shifts": "25:00"}, "shifts"),
        ({"tz": "Mars/Base"}, "tz"),
        ({"by": "week"}, "by"),
    ],
)
def test_bad_parameters_get_422_naming_the_field(
    client: tuple[TestClient, str], params: dict[str, str], field: str
) -> None:
    http, _ = client
    sign_in(http, "vera")

    answer = http.get("/api/analytics/utilization", params=params)

    assert answer.status_code == 422, answer.text
    assert answer.json()["detail"][0]["loc"] == ["query", field]


@pytest.mark.parametrize("report", ["utilization", "residences"])
@pytest.mark.parametrize("fmt", ["csv", "xlsx", "pdf"])
def test_exports_are_attachments_without_camera_credentials(
    client: tuple[TestClient, str], report: str, fmt: str
) -> None:
    http, secret = client

    answer = http.get(
        f"/api/exports/{report}.{fmt}",
        params={**WINDOW, "tz": "Europe/Berlin"},
        headers={"Authorization": f"Bearer {secret}"},
    )

    assert answer.status_code == 200, answer.text
    assert answer.headers["content-disposition"] == (
        f'attachment; filename="forgetrace-{report}-20241001T0600Z-20241001T0700Z.{fmt}"'
    )
    content = answer.content
    texts = [content.decode("latin-1")]
    if fmt == "xlsx":
        with zipfile.ZipFile(io.BytesIO(content)) as archive:
            texts += [archive.read(name).decode("utf-8") for name in archive.namelist()]
    if fmt == "pdf":
        texts += [page.extract_text() for page in PdfReader(io.BytesIO(content)).pages]
    assert not any(CREDENTIAL in text or "rtsp://" in text for text in texts)


def test_a_manager_downloads_the_residences_as_csv_and_xlsx(client: tuple[TestClient, str]) -> None:
    http, _ = client
    sign_in(http, "mona")

    as_csv = http.get("/api/exports/residences.csv", params=WINDOW)
    as_xlsx = http.get("/api/exports/residences.xlsx", params={**WINDOW, "tz": "Asia/Seoul"})

    assert as_csv.headers["content-type"] == "text/csv; charset=utf-8"
    rows = list(csv.DictReader(io.StringIO(as_csv.text)))
    assert [(r["region"], r["resting"]) for r in rows] == [("yard", "false"), ("forging", "true")]
    sheet = openpyxl.load_workbook(io.BytesIO(as_xlsx.content))["Residences"]
    assert sheet["F1"].value == "Start (Asia/Seoul)"
    assert sheet["F2"].value == datetime(2024, 10, 1, 15, 0)


def test_a_viewer_may_not_export(client: tuple[TestClient, str]) -> None:
    http, _ = client
    sign_in(http, "vera")

    assert http.get("/api/exports/utilization.pdf", params=WINDOW).status_code == 403
