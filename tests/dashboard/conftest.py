"""Browser tests: Debian's Chromium driven by Playwright against `dcmonitor serve`,
fed by emulated gateways streaming simulated thyristor drives in real time."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from browser_fleet import Fleet, start_fleet
from playwright.sync_api import Browser, ConsoleMessage, Page


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Fleet]:
    f = start_fleet(tmp_path_factory.mktemp("fleet") / "dashboard.db", 6)
    try:
        yield f
    finally:
        f.stop.set()
        f.server.close()


@pytest.fixture
def page(browser: Browser, request: pytest.FixtureRequest) -> Iterator[Page]:
    """A fresh page; an uncaught script error or a logged error fails the test, except the
    browser's own reports of a refused connection (the server restart test makes those), and
    of a 401 or 422, which the page shows to the user (sign-in and configuration tests)."""
    context = browser.new_context(viewport={"width": 1400, "height": 900})
    # Signed in as an admin of the module's fleet, as the login form would leave it.
    if "fleet" in request.fixturenames:
        token = request.getfixturevalue("fleet").server.admin_token
        context.add_init_script(f"sessionStorage.setItem('dcmonitor.token', {token!r})")
    pg = context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    network = ("net::ERR_CONNECTION_REFUSED", "WebSocket connection to",
               "the server responded with a status of 422",
               "the server responded with a status of 401")  # fmt: skip

    def console(m: ConsoleMessage) -> None:
        if m.type == "error" and not any(x in m.text for x in network):
            errors.append(m.text)

    pg.on("console", console)
    try:
        yield pg
    finally:
        context.close()
    assert errors == []
