"""The web app fed by the twin, as ``make demo`` runs it: four minutes of the ``demo`` scenario,
its three camera videos through the real pipeline (the shipped pose and activity models) into
the real backend, the workpieces registered by the run's MES feed, watched live in Chromium.

One fed backend serves the module's tests, in file order, as the run plays on. What is asserted
is what the twin makes true, not what a test wrote: every workpiece the twin places is on the
map where it was placed; the workpiece crane-1 takes up (the pipeline recognises that grasp)
turns Carried and moves with the crane; an earlier instant shows it still placed; an Error made
on purpose is resolved through its first suggestion, and a viewer is offered no recovery (the
API refuses one); each export of the fed log downloads and parses; and the camera page shows
each camera with the pipeline's detections drawn.
"""

from __future__ import annotations

import csv
import io
import re
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime, timedelta
from pathlib import Path

import openpyxl
import pypdf
import pytest
from playwright.sync_api import Browser, Page, expect

from backend.demo.twin import TwinFeeder
from backend.domain.events import WorkpieceRegistered
from backend.domain.timestamps import format_time
from backend.sites import load_site
from backend.store import open_store
from backend.store.users import ROLES, open_user_registry
from sim.mes_feed import mes_facts
from tests.e2e.conftest import Console, Shop, SignIn, screenshot
from tests.support.accounts import FAST_ARGON2, PASSWORD
from tests.support.live_backend import LiveBackend, wait_until
from workers.activity import OnnxActivityClassifier
from workers.perception import pipeline_estimator

MODELS = Path(__file__).resolve().parents[2] / "models"
SPEED = 8.0
"""The run's 240 s in about 30 s (or as fast as the pipeline goes): fast enough for CI, slow
enough to watch the carried workpiece move."""


@pytest.fixture(scope="module")
def twin_shop(
    tmp_path_factory: pytest.TempPathFactory, built_web_app: Path, demo_run_with_a_grasp: Path
) -> Iterator[Shop]:
    run = demo_run_with_a_grasp
    site = load_site(run / "site.yaml")
    url = f"sqlite:///{tmp_path_factory.mktemp('twin-shop') / 'twin.db'}"
    stop = threading.Event()
    with (
        open_store(url, migrate=True) as store,
        open_user_registry(url, hasher=FAST_ARGON2) as users,
    ):
        for role in ROLES:
            users.add(role, role, PASSWORD)
        backend = LiveBackend(store, None, site, users=users)
        backend.start()
        assert backend.app is not None
        feeder = TwinFeeder(
            run,
            store,
            site,
            pipeline_estimator(MODELS / "pose.onnx"),
            OnnxActivityClassifier(MODELS / "activity.onnx"),
            speed=SPEED,
            cameras=backend.app.state.cameras,
        )
        feed = threading.Thread(target=feeder.run, args=(stop,), name="twin-feed", daemon=True)
        feed.start()
        try:
            yield Shop(backend, store)
        finally:
            stop.set()
            feed.join(timeout=30)
            backend.stop()


@pytest.fixture(scope="module")
def placed(demo_run_with_a_grasp: Path) -> list[WorkpieceRegistered]:
    feed = mes_facts(demo_run_with_a_grasp / "truth" / "facts.jsonl")
    registered = [f for f in feed if isinstance(f, WorkpieceRegistered)]
    assert registered, "the run registers no workpiece"
    return registered


@contextmanager
def signed_in(browser: Browser, shop: Shop, role: str) -> Iterator[Page]:
    """A page signed in as ``role``; any console error fails the test."""
    console = Console()
    sign_in = SignIn(browser, shop, console)
    try:
        yield sign_in(role)
    finally:
        for context in sign_in.contexts:
            context.close()
    assert not console.errors, "\n".join(console.errors)


def fail_on_purpose(page: Page, crane: str, reason: str) -> int:
    """An operator's ``POST /api/commands/fail`` on the state as it is; the position it used."""
    csrf = page.request.get("/api/session").json()["csrf_token"]
    based_on: int = page.request.get("/api/state").json()["position"]
    answer = page.request.post(
        "/api/commands/fail",
        data={"crane": crane, "reason": reason, "based_on": based_on},
        headers={"X-CSRF-Token": csrf},
    )
    assert answer.status == 201, answer.text()
    return based_on


def test_the_map_shows_every_workpiece_the_twin_placed_and_the_carried_one_moves(
    browser: Browser, twin_shop: Shop, placed: list[WorkpieceRegistered]
) -> None:
    with signed_in(browser, twin_shop, "viewer") as page:
        for fact in placed:  # the MES feed registers them as the run reaches their arrival
            marker = page.locator(f"svg [data-workpiece='{fact.workpiece}']")
            expect(marker).to_have_attribute("data-x", str(round(fact.x)), timeout=60_000)
        expect(page.locator("svg [data-workpiece]")).to_have_count(len(placed))
        screenshot(page, "map-twin")

        # crane-1 takes WP1 up at 2 min 32 s of the run; the pipeline decides it some seconds on
        carried = page.locator("svg [data-workpiece='WP1']")
        expect(carried).to_have_attribute("data-state", "Carried", timeout=120_000)
        crane = page.locator("svg [data-crane='crane-1']")
        expect(crane).to_have_attribute("data-state", "Holding")
        taken_at = carried.get_attribute("data-x")
        expect(carried).not_to_have_attribute("data-x", taken_at or "", timeout=60_000)
        screenshot(page, "map-twin-carried")


def test_time_travel_shows_the_carried_workpiece_where_it_lay_before(
    browser: Browser, twin_shop: Shop
) -> None:
    # just after WP1's registration, as logged (moved to now): it lies where it arrived. The
    # run plays ahead of the wall clock (SPEED), so wait until that instant is in the past.
    (arrival,) = [
        f
        for f in twin_shop.store.read()
        if isinstance(f, WorkpieceRegistered) and f.workpiece == "WP1"
    ]
    moment = arrival.time + timedelta(seconds=1)
    wait_until(lambda: datetime.now(UTC) > moment, "WP1's arrival in the past", 120)
    with signed_in(browser, twin_shop, "viewer") as page:
        page.goto(f"/#/replay?at={format_time(moment)}")

        expect(page.get_by_test_id("mode")).to_contain_text("REPLAY")
        piece = page.locator("svg [data-workpiece='WP1']")
        expect(piece).to_have_attribute("data-state", "Placed")
        expect(piece).to_have_attribute("data-x", str(round(arrival.x)))
        screenshot(page, "time-travel-twin")

        page.get_by_test_id("go-live").click()

        expect(page.get_by_test_id("mode")).to_have_text("LIVE")
        expect(piece).to_have_attribute("data-state", "Carried")


def test_an_error_made_on_purpose_is_resolved_through_its_first_suggestion(
    browser: Browser, twin_shop: Shop
) -> None:
    with signed_in(browser, twin_shop, "operator") as page:
        fail_on_purpose(page, "crane-2", "a test of the Error queue")
        crane_2 = page.locator("svg [data-crane='crane-2']")
        first = page.request.get("/api/cranes/crane-2/suggestions").json()["suggestions"][0]

        page.get_by_role("link", name="Errors").click()
        card = page.locator("[data-error-crane='crane-2']")
        expect(card).to_contain_text(first["summary"])
        page.get_by_test_id("apply-crane-2-1").click()

        expect(page.get_by_test_id("notice")).to_contain_text("recorded")
        page.get_by_role("link", name="Live map").click()
        expect(crane_2).not_to_have_attribute("data-state", "Error")


def test_a_viewer_is_shown_no_recovery_and_the_api_refuses_one(
    browser: Browser, twin_shop: Shop
) -> None:
    with signed_in(browser, twin_shop, "operator") as page:  # an Error for the viewer to see
        based_on = fail_on_purpose(page, "crane-2", "for the viewer's check")
    with signed_in(browser, twin_shop, "viewer") as page:
        page.get_by_role("link", name="Errors").click()
        card = page.locator("[data-error-crane='crane-2']")
        expect(card.locator("ol.suggestions > li").first).to_be_visible()
        expect(page.get_by_role("button", name="Apply")).to_have_count(0)
        expect(page.get_by_role("button", name="Record recovery")).to_have_count(0)

        refused = page.request.post(
            "/api/commands/recover",
            data={"crane": "crane-2", "to": "idle", "reason": "not mine", "based_on": based_on},
            headers={"X-CSRF-Token": page.request.get("/api/session").json()["csrf_token"]},
        )
        assert refused.status == 403, refused.text()


def test_every_export_of_the_fed_log_downloads_and_parses(
    browser: Browser, twin_shop: Shop
) -> None:
    with signed_in(browser, twin_shop, "manager") as page:
        page.get_by_role("link", name="Reports").click()
        files: dict[str, bytes] = {}
        for report in ("utilization", "residences"):
            for fmt in ("csv", "xlsx", "pdf"):
                with page.expect_download() as download:
                    page.get_by_test_id(f"download-{report}-{fmt}").click()
                files[f"{report}.{fmt}"] = download.value.path().read_bytes()

    residences = list(csv.reader(io.StringIO(files["residences.csv"].decode("utf-8-sig"))))
    assert any("WP1" in row for row in residences), residences
    utilization = files["utilization.csv"].decode("utf-8-sig")
    assert "Crane 1" in utilization
    for report in ("utilization", "residences"):
        assert openpyxl.load_workbook(
            io.BytesIO(files[f"{report}.xlsx"]), read_only=True
        ).sheetnames
        assert len(pypdf.PdfReader(io.BytesIO(files[f"{report}.pdf"])).pages) >= 1


def test_the_camera_page_shows_each_camera_with_the_pipelines_detections(
    browser: Browser, twin_shop: Shop
) -> None:
    with signed_in(browser, twin_shop, "viewer") as page:
        page.get_by_role("link", name="Cameras").click()
        for camera in ("c1", "c2", "c3"):
            card = page.locator(f"[data-camera='{camera}']")
            # live while the run plays, down once its files have ended
            expect(card).to_have_attribute("data-state", re.compile("live|down"), timeout=30_000)
            image = card.locator("img")
            expect(image).to_be_visible(timeout=30_000)
            image.evaluate("image => image.decode()")
            assert image.evaluate("image => image.naturalWidth") > 0
        screenshot(page, "cameras-twin")
