"""The web console in a real browser: Debian's chromium driven by Playwright, against a real `piezod serve`.

Every test's page refuses requests that would leave 127.0.0.1 (and counts them), and fails on a
script error. Screenshots of what each test saw are saved under the pytest temp dir (``screens``).
``.ci/run`` installs chromium and sets PIEZOD_REQUIRE_BROWSER, so that there they run, not skip.
"""

from __future__ import annotations

import os
import re
import shutil
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from tests.processes import Server

if not os.environ.get("PIEZOD_REQUIRE_BROWSER"):
    pytest.importorskip("playwright.sync_api")
from playwright.sync_api import Browser, Page, Request, Route, sync_playwright

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
LAPTOP = {"width": 1280, "height": 800}
PHONE = {"width": 390, "height": 844}

pytestmark = pytest.mark.timeout(180)


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    """Chromium, for one module's tests: Playwright's synchronous API runs an event loop of its own while it
    is open, and the asynchronous tests after these need theirs."""
    if CHROMIUM is None:
        if os.environ.get("PIEZOD_REQUIRE_BROWSER"):
            pytest.fail("PIEZOD_REQUIRE_BROWSER is set but there is no chromium (apt install chromium)")
        pytest.skip("no chromium here (apt install chromium)")
    with sync_playwright() as playwright:
        launched = playwright.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        yield launched
        launched.close()


@pytest.fixture(scope="session")
def screens(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("screens")


@dataclass
class Console:
    """A page of the console at ``url``, with what it asked for and what went wrong in it."""

    page: Page
    url: str
    screens: Path
    requests: list[str] = field(default_factory=list)
    refused: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)

    def open(self, view: str = "#/robots") -> None:
        self.page.goto(f"{self.url}/{view}")
        self.page.wait_for_function("() => window.piezod !== undefined")

    def shot(self, name: str, *, full_page: bool = False) -> Path:
        path = self.screens / f"{name}.png"
        self.page.screenshot(path=str(path), full_page=full_page)
        return path

    def check(self) -> None:
        """Nothing left 127.0.0.1 and no script failed."""
        assert self.requests, "the page asked for nothing"
        assert not self.refused, self.refused
        assert not self.errors, self.errors


def console_page(browser: Browser, url: str, screens: Path, viewport: dict[str, int] = LAPTOP) -> Console:
    context = browser.new_context(viewport=viewport)  # type: ignore[arg-type]
    page = context.new_page()
    console = Console(page, url, screens)

    def refuse(route: Route, request: Request) -> None:
        console.refused.append(request.url)
        route.abort()

    # matched in the browser's driver: requests to the daemon are never held for Python (a test that waits
    # for the daemon in Python would hold them); every other one is refused here, and counted
    page.route(re.compile(rf"^(?!{re.escape(url)}/)"), refuse)
    page.on("request", lambda request: console.requests.append(request.url))
    page.on("pageerror", lambda err: console.errors.append(f"{err}"))
    return console


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """`piezod serve` with its built-in emulated robot (and its camera), no API key."""
    served = Server(None, tmp_path_factory.mktemp("state"))
    yield served
    served.stop()


@pytest.fixture
def console(browser: Browser, server: Server, screens: Path) -> Iterator[Console]:
    page = console_page(browser, server.url, screens)
    yield page
    page.page.context.close()
