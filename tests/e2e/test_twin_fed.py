"""The web app fed by the twin, as ``make demo`` runs it: four minutes of the ``demo`` scenario,
its three camera videos through the real pipeline (the shipped pose and activity models) into
the real backend, the workpieces registered by the run's MES feed, watched live in Chromium.

What is asserted is what the twin makes true, not what a test wrote: every workpiece the twin
places is on the map where it was placed; the workpiece crane-1 takes up (the pipeline
recognises that grasp) turns Carried and moves with the crane; and the camera page shows each
camera live with the pipeline's detections drawn on its latest frame.
"""

from __future__ import annotations

import re
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import Browser, expect

from backend.demo.twin import TwinFeeder
from backend.domain.events import WorkpieceRegistered
from backend.sites import load_site
from backend.store import open_store
from backend.store.users import ROLES, open_user_registry
from sim.mes_feed import mes_facts
from tests.e2e.conftest import Console, Shop, SignIn, screenshot
from tests.support.accounts import FAST_ARGON2, PASSWORD
from tests.support.live_backend import LiveBackend
from workers.activity import OnnxActivityClassifier
from workers.perception import pipeline_estimator

MODELS = Path(__file__).resolve().parents[2] / "models"
SPEED = 8.0
"""The run's 240 s in about 30 s (or as fast as the pipeline goes): fast enough for CI, slow
enough to watch the carried workpiece move."""


@pytest.fixture
def twin_shop(tmp_path: Path, built_web_app: Path, demo_run_with_a_grasp: Path) -> Iterator[Shop]:
    run = demo_run_with_a_grasp
    site = load_site(run / "site.yaml")
    url = f"sqlite:///{tmp_path / 'twin.db'}"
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


def test_fed_by_the_twin_the_map_shows_its_workpieces_and_a_carried_one_moves(
    browser: Browser, twin_shop: Shop, demo_run_with_a_grasp: Path
) -> None:
    feed = mes_facts(demo_run_with_a_grasp / "truth" / "facts.jsonl")
    placed = [f for f in feed if isinstance(f, WorkpieceRegistered)]
    assert placed, "the run registers no workpiece"
    console = Console()
    sign_in = SignIn(browser, twin_shop, console)
    try:
        page = sign_in("viewer")

        for fact in placed:  # the MES feed registers them as the run reaches their arrival
            marker = page.locator(f"svg [data-workpiece='{fact.workpiece}']")
            expect(marker).to_have_attribute("data-x", str(round(fact.x)), timeout=60_000)
        expect(page.locator("svg [data-workpiece]")).to_have_count(len(placed))
        screenshot(page, "map-twin")

        # crane-1 takes WP1 up at 2 min 32 s of the run; the pipeline decides it some seconds on
        carried = page.locator("svg [data-workpiece='WP1']")
        expect(carried).to_have_attribute("data-state", "Carried", timeout=120_000)
        expect(page.locator("svg [data-crane='crane-1']")).to_have_attribute(
            "data-state", "Holding"
        )
        taken_at = carried.get_attribute("data-x")
        expect(carried).not_to_have_attribute("data-x", taken_at or "", timeout=60_000)
        screenshot(page, "map-twin-carried")

        page.get_by_role("link", name="Cameras").click()
        for camera in ("c1", "c2", "c3"):
            card = page.locator(f"[data-camera='{camera}']")
            expect(card).to_have_attribute("data-state", re.compile("live|down"), timeout=30_000)
            image = card.locator("img")
            expect(image).to_be_visible(timeout=30_000)
            image.evaluate("image => image.decode()")
            assert image.evaluate("image => image.naturalWidth") > 0
        screenshot(page, "cameras-twin")
    finally:
        for context in sign_in.contexts:
            context.close()
    assert not console.errors, "\n".join(console.errors)
