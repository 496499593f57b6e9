"""The browser tests' world: a real backend on a loopback port, fed real facts, and Debian's
Chromium driven by Playwright (its bundled browsers are never downloaded).

Each test gets its own store and server (isolation), signs in through the login page as the
role it plays, and fails on any console error or uncaught page error. Screenshots go to
``var/screenshots/`` at 1920x1080 and 1280x800.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from playwright.sync_api import (
    Browser,
    BrowserContext,
    ConsoleMessage,
    Page,
    Playwright,
    sync_playwright,
)
from playwright.sync_api import expect as expect_that

from backend.api.app import WEB_APP
from backend.domain.events import ActivityObserved, CranePosition, Fact, WorkpieceRegistered
from backend.sites import default_site
from backend.store import EventStore, open_store
from backend.store.users import ROLES, open_user_registry
from tests.support.accounts import FAST_ARGON2, PASSWORD
from tests.support.live_backend import LiveBackend

CHROMIUM = Path("/usr/bin/chromium")
SCREENSHOTS = Path(__file__).resolve().parents[2] / "var" / "screenshots"
VIEWPORTS = {"1920x1080": (1920, 1080), "1280x800": (1280, 800)}
SITE = default_site()
T0 = (datetime.now(UTC) - timedelta(hours=2)).replace(microsecond=0)
"""The shift's first fact: two hours ago, so the reports' default range (24 h) holds it."""


def at(seconds: float) -> datetime:
    return T0 + timedelta(seconds=seconds)


SHIFT: list[Fact] = [
    WorkpieceRegistered(time=at(0), workpiece="WP1", x=6_000.0, y=20_000.0),
    WorkpieceRegistered(time=at(60), workpiece="WP2", x=30_000.0, y=8_000.0),
    WorkpieceRegistered(time=at(120), workpiece="WP3", x=62_000.0, y=17_000.0),
    ActivityObserved(time=at(180), crane="crane-1", activity="grasp", x=30_000.0, y=8_000.0, z=0.0),
]
"""WP1 in furnace 1, WP2 on the yard floor, WP3 at the press; crane-1 takes WP2 up at 3 min."""
POSITIONS = [
    CranePosition(time=at(170), crane="crane-1", x=30_000.0, y=8_000.0, z=0.0),
    CranePosition(time=at(175), crane="crane-2", x=12_000.0, y=12_000.0, z=5_000.0),
    CranePosition(time=at(190), crane="crane-1", x=34_000.0, y=9_000.0, z=3_000.0),
]


@dataclass
class Shop:
    backend: LiveBackend
    store: EventStore

    @property
    def url(self) -> str:
        return self.backend.url


@pytest.fixture(scope="session")
def built_web_app() -> Path:
    if not (WEB_APP / "index.html").is_file():
        pytest.fail(
            f"the web app is not built ({WEB_APP}): run `make frontend/dist`", pytrace=False
        )
    return WEB_APP


@pytest.fixture
def shop(tmp_path: Path, built_web_app: Path) -> Iterator[Shop]:
    url = f"sqlite:///{tmp_path / 'shop.db'}"
    with (
        open_store(url, migrate=True) as store,
        open_user_registry(url, hasher=FAST_ARGON2) as users,
    ):
        for role in ROLES:
            users.add(role, role, PASSWORD)
        store.append(SHIFT)
        store.append_positions(POSITIONS)
        backend = LiveBackend(store, None, SITE, users=users)
        backend.start()
        try:
            yield Shop(backend, store)
        finally:
            backend.stop()


@pytest.fixture(scope="session")
def playwright() -> Iterator[Playwright]:
    with sync_playwright() as driver:
        yield driver


@pytest.fixture(scope="session")
def browser(playwright: Playwright) -> Iterator[Browser]:
    if not CHROMIUM.exists():
        pytest.fail(f"{CHROMIUM} is missing: run scripts/ensure-system-packages.sh", pytrace=False)
    # --no-sandbox: CI and the development machines run as root, where Chromium's sandbox
    # cannot start; the browser only ever opens our own loopback server.
    browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=["--no-sandbox"])
    yield browser
    browser.close()


class Console:
    """Every console error and uncaught exception of a page: a test fails if there is one,
    unless the test said it expects it (``SignIn.tolerate``: a server stopped on purpose)."""

    def __init__(self) -> None:
        self.errors: list[str] = []
        self.tolerated: list[re.Pattern[str]] = []

    def watch(self, page: Page) -> None:
        page.on("console", self._console)
        page.on("pageerror", lambda error: self.errors.append(f"page error: {error}"))

    def _console(self, message: ConsoleMessage) -> None:
        if message.type != "error":
            return
        text = f"console {message.type}: {message.text} {message.location}"
        if not any(pattern.search(text) for pattern in self.tolerated):
            self.errors.append(text)


class SignIn:
    """``sign_in(role)``: a fresh browser context signed in through the login page."""

    def __init__(self, browser: Browser, shop: Shop, console: Console) -> None:
        self.browser, self.shop, self.console = browser, shop, console
        self.contexts: list[BrowserContext] = []

    def tolerate(self, pattern: str) -> None:
        """Console errors matching ``pattern`` (a regex) are expected from now on."""
        self.console.tolerated.append(re.compile(pattern))

    def __call__(self, role: str) -> Page:
        context = self.browser.new_context(
            base_url=self.shop.url, viewport={"width": 1920, "height": 1080}, accept_downloads=True
        )
        context.set_default_timeout(10_000)
        self.contexts.append(context)
        page = context.new_page()
        self.console.watch(page)
        page.goto("/")
        page.get_by_label("Username").fill(role)
        page.get_by_label("Password").fill(PASSWORD)
        page.get_by_role("button", name="Sign in").click()
        expect_that(page.get_by_test_id("who")).to_contain_text(f"({role})")
        return page


@pytest.fixture
def sign_in(browser: Browser, shop: Shop) -> Iterator[SignIn]:
    console = Console()
    signer = SignIn(browser, shop, console)
    yield signer
    for context in signer.contexts:
        context.close()
    assert not console.errors, "\n".join(console.errors)


def screenshot(page: Page, name: str) -> None:
    """``var/screenshots/<name>-<viewport>.png`` at both sizes; the page keeps 1920x1080."""
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    for label, (width, height) in reversed(VIEWPORTS.items()):
        page.set_viewport_size({"width": width, "height": height})
        page.screenshot(path=SCREENSHOTS / f"{name}-{label}.png")
