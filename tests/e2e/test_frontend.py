"""The web app in a real Chromium against the real backend (issue 7's checks).

The shop of ``conftest.SHIFT``: three workpieces registered, crane-1 carrying WP2. Every wait
is Playwright's auto-waiting ``expect`` (a deadline, never a fixed sleep); any console error
fails the test (``conftest.sign_in``).
"""

from __future__ import annotations

import csv
import io
from datetime import UTC, datetime
from typing import Any

import numpy as np
import openpyxl
import pypdf
from playwright.sync_api import Page, expect

from backend.camera_board import CameraFrame, CameraReport
from backend.domain.events import (
    ActivityObserved,
    CranePosition,
    CraneRecovered,
    WorkpieceRegistered,
)
from backend.store.evidence import Keyframe, evidence_beside
from tests.e2e.conftest import SITE, Shop, SignIn, at, screenshot
from workers.camera_reports import annotated_jpeg
from workers.evidence import keyframes
from workers.perception import PerceptionStep


def workpiece(page: Page, piece: str) -> Any:
    return page.locator(f"svg [data-workpiece='{piece}']")


def crane(page: Page, crane_id: str) -> Any:
    return page.locator(f"svg [data-crane='{crane_id}']")


def csrf(page: Page) -> str:
    token: str = page.request.get("/api/session").json()["csrf_token"]
    return token


def test_the_live_map_shows_every_workpiece_and_a_carried_one_moves(
    sign_in: SignIn, shop: Shop
) -> None:
    page = sign_in("viewer")

    expect(page.get_by_test_id("mode")).to_have_text("LIVE")
    for piece in ("WP1", "WP2", "WP3"):
        expect(workpiece(page, piece)).to_be_visible()
    expect(workpiece(page, "WP1")).to_have_attribute("data-state", "Placed")
    expect(workpiece(page, "WP2")).to_have_attribute("data-state", "Carried")
    expect(crane(page, "crane-1")).to_have_attribute("data-state", "Holding")
    expect(page.get_by_test_id("connection")).to_have_attribute("data-connection", "live")
    screenshot(page, "map-live")

    shop.store.append_positions(
        [CranePosition(time=at(600), crane="crane-1", x=45_000.0, y=11_000.0, z=4_000.0)]
    )

    expect(workpiece(page, "WP2")).to_have_attribute("data-x", "45000")
    expect(crane(page, "crane-1")).to_have_attribute("data-x", "45000")
    expect(workpiece(page, "WP1")).to_have_attribute("data-x", "6000")  # placed: stays put

    workpiece(page, "WP1").click()
    details = page.get_by_test_id("details")
    expect(details).to_contain_text("Workpiece WP1")
    expect(details).to_contain_text("furnace-1")
    screenshot(page, "map-details")


def test_time_travel_shows_a_past_instant(sign_in: SignIn, shop: Shop) -> None:
    page = sign_in("viewer")
    moment = at(90)  # WP1 and WP2 registered, WP3 not yet, nothing carried

    page.goto(f"/#/replay?at={moment.isoformat().replace('+00:00', 'Z')}")

    expect(page.get_by_test_id("mode")).to_contain_text("REPLAY")
    expect(workpiece(page, "WP1")).to_be_visible()
    expect(workpiece(page, "WP2")).to_have_attribute("data-state", "Placed")
    expect(workpiece(page, "WP3")).to_have_count(0)
    screenshot(page, "time-travel")

    page.get_by_test_id("step-forward").click()  # the next fact: WP3's registration

    expect(workpiece(page, "WP3")).to_be_visible()
    expect(workpiece(page, "WP2")).to_have_attribute("data-state", "Placed")

    page.get_by_test_id("go-live").click()

    expect(page.get_by_test_id("mode")).to_have_text("LIVE")
    expect(workpiece(page, "WP2")).to_have_attribute("data-state", "Carried")


def fail_crane_2(shop: Shop) -> ActivityObserved:
    """A release seen while crane-2 holds nothing: the FSM's Fail, crane-2 in Error."""
    release = ActivityObserved(
        time=at(300), crane="crane-2", activity="release", x=12_000.0, y=12_000.0, z=0.0
    )
    shop.store.append([release])
    return release


def test_an_operator_resolves_an_error_through_the_first_suggestion(
    sign_in: SignIn, shop: Shop
) -> None:
    release = fail_crane_2(shop)
    # what perception would have kept of the release it saw (POST /api/ingest/evidence)
    crop, frame = np.full((112, 112, 3), 150, np.uint8), np.full((480, 640, 3), 60, np.uint8)
    seen = keyframes({"c2": [(release.time, crop)]}, {"c2": frame}, at(305), release.time)
    evidence_beside(shop.store).put(
        [Keyframe(release.event_id, k.camera, k.kind, k.time, k.jpeg) for k in seen]
    )
    page = sign_in("operator")
    expect(crane(page, "crane-2")).to_have_attribute("data-state", "Error")
    first = page.request.get("/api/cranes/crane-2/suggestions").json()["suggestions"][0]
    expected = {"idle": "Idle", "holding": "Holding"}[first["recover"]["to"]]

    page.get_by_role("link", name="Errors").click()
    card = page.locator("[data-error-crane='crane-2']")
    expect(card).to_be_visible()
    expect(card).to_contain_text(first["summary"])
    shown = card.locator(f"[data-event='{release.event_id}'] img")
    expect(shown).to_have_attribute("alt", "what c2 saw")
    expect(shown).to_be_visible()
    shown.evaluate("image => image.decode()")  # resolves once loaded; rejects if it cannot be
    assert shown.evaluate("image => image.naturalWidth") == 112
    link = card.locator(f"[data-event='{release.event_id}'] a")
    expect(link).to_have_attribute("href", f"/api/events/{release.event_id}/evidence/c2/frame")
    screenshot(page, "errors")

    page.get_by_test_id("apply-crane-2-1").click()

    expect(page.get_by_test_id("notice")).to_contain_text("recorded")
    expect(page.get_by_test_id("all-clear")).to_be_visible()
    page.get_by_role("link", name="Live map").click()
    expect(crane(page, "crane-2")).to_have_attribute("data-state", expected)
    if expected == "Holding":
        held = first["recover"]["workpiece"]
        expect(workpiece(page, held)).to_have_attribute("data-state", "Carried")


def test_an_operator_puts_a_held_workpiece_down_where_it_was_seen_picked_on_the_map(
    sign_in: SignIn, shop: Shop
) -> None:
    page = sign_in("operator")
    answer = page.request.post(
        "/api/commands/fail",
        data={"crane": "crane-1", "reason": "the tongs jammed", "based_on": 4},
        headers={"X-CSRF-Token": csrf(page)},
    )
    assert answer.status == 201, answer.text()
    page.get_by_role("link", name="Errors").click()
    form = page.get_by_test_id("manual-crane-1")
    picker = page.get_by_test_id("put-down-map-crane-1")
    expect(picker).to_be_visible()

    box = picker.bounding_box()
    assert box is not None
    page.mouse.click(box["x"] + 0.3 * box["width"], box["y"] + 0.55 * box["height"])
    expect(form.locator("input[name='x']")).not_to_have_value("")
    picked_x = float(form.locator("input[name='x']").input_value())
    picked_y = float(form.locator("input[name='y']").input_value())
    form.locator("textarea[name='reason']").fill("WP2 lies by the yard column, seen from the cab")
    form.get_by_role("button", name="Record recovery").click()

    expect(page.get_by_test_id("notice")).to_contain_text("RecoverIdle")
    (recovered,) = [f for f in shop.store.read() if isinstance(f, CraneRecovered)]
    assert (recovered.to, recovered.x, recovered.y) == ("idle", picked_x, picked_y)
    page.get_by_role("link", name="Live map").click()
    expect(workpiece(page, "WP2")).to_have_attribute("data-state", "Placed")
    expect(workpiece(page, "WP2")).to_have_attribute("data-x", str(round(picked_x)))


def test_a_stale_recovery_is_explained(sign_in: SignIn, shop: Shop) -> None:
    fail_crane_2(shop)
    page = sign_in("operator")
    page.goto("/#/errors")
    expect(page.locator("[data-error-crane='crane-2']")).to_be_visible()
    # Someone else recovers crane-2 first, after this page drew its state.
    answer = page.request.post(
        "/api/commands/recover",
        data={"crane": "crane-2", "to": "idle", "reason": "fixed at the crane", "based_on": 5},
        headers={"X-CSRF-Token": csrf(page)},
    )
    assert answer.status == 201, answer.text()
    # The page follows the live stream: the Error is gone without a reload.
    expect(page.get_by_test_id("all-clear")).to_be_visible()


def test_a_manager_downloads_every_export(sign_in: SignIn, shop: Shop) -> None:
    page = sign_in("manager")
    page.get_by_role("link", name="Reports").click()
    expect(page.get_by_test_id("download-utilization-csv")).to_be_visible()
    screenshot(page, "reports")
    # arrived this very second: "To" shows minutes, but an untouched "To" means up to now
    arrived = datetime.now(UTC).replace(microsecond=0)
    shop.store.append([WorkpieceRegistered(time=arrived, workpiece="WP7", x=20_000.0, y=8_000.0)])

    files: dict[str, bytes] = {}
    for report in ("utilization", "residences"):
        for fmt in ("csv", "xlsx", "pdf"):
            with page.expect_download() as download:
                page.get_by_test_id(f"download-{report}-{fmt}").click()
            saved = download.value.path()
            assert download.value.suggested_filename.endswith(f".{fmt}")
            files[f"{report}.{fmt}"] = saved.read_bytes()

    for report in ("utilization", "residences"):
        rows = list(csv.reader(io.StringIO(files[f"{report}.csv"].decode("utf-8-sig"))))
        assert len(rows) > 1, rows
        workbook = openpyxl.load_workbook(io.BytesIO(files[f"{report}.xlsx"]), read_only=True)
        assert workbook.sheetnames
        pdf = pypdf.PdfReader(io.BytesIO(files[f"{report}.pdf"]))
        assert len(pdf.pages) >= 1
    residences = "".join(
        page.extract_text() for page in pypdf.PdfReader(io.BytesIO(files["residences.pdf"])).pages
    )
    assert "WP1" in residences
    assert "WP1" in files["residences.csv"].decode("utf-8-sig")
    assert "WP7" in files["residences.csv"].decode("utf-8-sig")


def test_a_viewer_sees_no_recover_buttons_and_the_api_refuses(sign_in: SignIn, shop: Shop) -> None:
    fail_crane_2(shop)
    page = sign_in("viewer")
    expect(page.get_by_role("link", name="Reports")).to_have_count(0)

    page.get_by_role("link", name="Errors").click()
    card = page.locator("[data-error-crane='crane-2']")
    expect(card).to_be_visible()
    expect(card.locator("ol.suggestions > li").first).to_be_visible()
    expect(page.get_by_role("button", name="Apply")).to_have_count(0)
    expect(page.get_by_role("button", name="Record recovery")).to_have_count(0)
    screenshot(page, "errors-viewer")

    answer = page.request.post(
        "/api/commands/recover",
        data={"crane": "crane-2", "to": "idle", "reason": "not mine to do", "based_on": 5},
        headers={"X-CSRF-Token": csrf(page)},
    )
    assert answer.status == 403, answer.text()
    assert page.request.get("/api/exports/utilization.csv").status == 403
    page.get_by_role("link", name="Live map").click()
    workpiece(page, "WP1").click()
    expect(page.get_by_test_id("details")).to_contain_text("Workpiece WP1")
    expect(page.get_by_test_id("register-mode")).to_have_count(0)
    expect(page.get_by_test_id("dispatch-submit")).to_have_count(0)


def test_an_operator_registers_a_workpiece_by_clicking_its_place_then_dispatches_it(
    sign_in: SignIn, shop: Shop
) -> None:
    page = sign_in("operator")
    expect(workpiece(page, "WP1")).to_be_visible()

    page.get_by_test_id("register-mode").click()
    expect(page.get_by_test_id("register-hint")).to_be_visible()
    # inside furnace-2, which the yard's polygon also covers: the form names the furnace
    page.locator("svg [data-region='furnace-2']").click()
    expect(page.get_by_test_id("picked")).to_be_visible()  # the place is marked on the map
    expect(page.get_by_test_id("register-form")).to_contain_text("(furnace-2)")
    page.get_by_test_id("register-id").fill("WP9")
    screenshot(page, "map-register")
    page.get_by_test_id("register-submit").click()

    expect(page.get_by_test_id("command-notice")).to_have_text("Registered WP9.")
    (registered,) = [
        f for f in shop.store.read() if isinstance(f, WorkpieceRegistered) and f.workpiece == "WP9"
    ]
    assert registered.by == "operator"
    assert 0 < registered.x < SITE.floorplan.width_mm
    assert 0 < registered.y < SITE.floorplan.depth_mm
    marker = workpiece(page, "WP9")
    expect(marker).to_have_attribute("data-x", str(round(registered.x)))
    expect(marker).to_have_attribute("data-state", "Placed")
    expect(page.locator("[data-workpiece-row='WP9']")).to_contain_text("furnace-2")

    marker.click()
    page.get_by_test_id("dispatch-submit").click()

    expect(page.get_by_test_id("command-notice")).to_have_text("Dispatched WP9.")
    expect(marker).to_have_count(0)
    dispatched = [f for f in shop.store.read() if getattr(f, "workpiece", None) == "WP9"]
    assert [f.type for f in dispatched] == ["WorkpieceRegistered", "WorkpieceDispatched"]


def test_the_other_pages_draw(sign_in: SignIn, shop: Shop) -> None:
    page = sign_in("manager")
    for link, ready, name in (
        ("Workpieces", "svg.gantt-chart", "workpieces"),
        ("Cranes", "[data-testid='utilization'] table", "cranes"),
        ("Event log", "[data-testid='events'] tbody tr", "events"),
    ):
        page.get_by_role("link", name=link).click()
        expect(page.locator(ready).first).to_be_visible()
        screenshot(page, name)
    page.get_by_test_id("sign-out").click()
    expect(page.get_by_test_id("login")).to_be_visible()
    screenshot(page, "login")


def test_the_cranes_page_compares_the_cranes_utilization_shift_by_shift(
    sign_in: SignIn, shop: Shop
) -> None:
    page = sign_in("manager")

    page.get_by_role("link", name="Cranes").click()

    chart = page.get_by_test_id("utilization-trend")
    expect(chart).to_be_visible()  # the last 24 h by shift: at least three periods
    expect(chart.locator("polyline")).to_have_count(len(SITE.cranes))
    crane_1 = chart.locator("polyline[data-crane='crane-1']")
    points = (crane_1.get_attribute("points") or "").split()
    periods = page.locator("[data-testid='utilization'] section.usage h2")
    # one point per period; the sections are the whole range, the chart, and one per period
    expect(periods).to_have_count(len(points) + 2)
    expect(chart.locator("title").first).to_contain_text("operations")


def test_a_lost_connection_is_shown_and_the_stream_resumes_without_a_gap(
    sign_in: SignIn, shop: Shop
) -> None:
    page = sign_in("viewer")
    banner = page.get_by_test_id("connection")
    expect(banner).to_have_attribute("data-connection", "live")
    expect(workpiece(page, "WP2")).to_have_attribute("data-state", "Carried")

    # the browser's reconnection attempts fail while the server is down (Chromium may log
    # each refused one): expected here
    sign_in.tolerate(r"/api/live|ERR_CONNECTION_REFUSED")
    shop.backend.stop()
    expect(banner).to_have_attribute("data-connection", "reconnecting")
    expect(banner).to_be_visible()
    expect(banner).to_contain_text("Connection to the shop lost")
    screenshot(page, "map-connection-lost")

    # crane-1 puts WP2 down while the wall screen is cut off
    shop.store.append(
        [
            ActivityObserved(
                time=at(700), crane="crane-1", activity="release", x=45_000.0, y=11_000.0, z=0.0
            )
        ]
    )
    shop.backend.start()

    expect(banner).to_have_attribute("data-connection", "live")
    expect(banner).to_be_hidden()
    expect(workpiece(page, "WP2")).to_have_attribute("data-state", "Placed")
    expect(crane(page, "crane-1")).to_have_attribute("data-state", "Idle")


def test_the_cameras_page_shows_each_cameras_health_and_latest_frame(
    sign_in: SignIn, shop: Shop
) -> None:
    assert shop.backend.app is not None
    board = shop.backend.app.state.cameras  # what POST /api/ingest/cameras fills
    image = np.full((480, 640, 3), 70, np.uint8)
    step = PerceptionStep(time=at(200), detections={}, tracks={"c1": []}, positions=[])
    board.report(
        [
            CameraReport("c1", "live", 1.0, 200, at(200), 0, None),
            CameraReport("c2", "down", 0.0, 150, at(150), 3, "rtsp://*:*@10.0.0.6/s: timed out"),
        ]
    )
    board.show_frame("c1", CameraFrame(at(200), annotated_jpeg(image, step, "c1")))
    page = sign_in("viewer")

    page.get_by_role("link", name="Cameras").click()

    c1, c2, c3 = (page.locator(f"[data-camera='{c}']") for c in ("c1", "c2", "c3"))
    expect(c1).to_have_attribute("data-state", "live")
    expect(c1.locator("[data-field='frame-rate']")).to_have_text("1.00 /s")
    expect(c1.locator("img")).to_be_visible()
    c1.locator("img").evaluate("image => image.decode()")  # resolves once the frame loaded
    assert c1.locator("img").evaluate("image => image.naturalWidth") == 640
    expect(c2.locator(".camera-state")).to_have_text("● down")
    expect(c2.locator("[data-field='last-error']")).to_have_text("rtsp://*:*@10.0.0.6/s: timed out")
    expect(c3.locator(".camera-state")).to_have_text("● no report")
    screenshot(page, "cameras")

    board.report([CameraReport("c3", "live", 1.0, 5, at(205), 0, None)])
    expect(c3).to_have_attribute("data-state", "live")  # the page polls: no reload
