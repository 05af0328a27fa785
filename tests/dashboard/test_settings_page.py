"""The settings page in Debian's Chromium: the OPC UA endpoint a PLC connects to, and an
admin adding a webhook, sending a test delivery and reading its delivery log, against a
real `dcmonitor serve` and a local receiver that first fails, then recovers."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import pytest
from browser_fleet import signed_in
from playwright.sync_api import Browser, expect

from serving import ServeProcess, free_port
from webhook_receiver import Receiver

TIMEOUT_MS = 20_000


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServeProcess]:
    tmp = tmp_path_factory.mktemp("settings")
    s = ServeProcess(tmp / "settings.db",
                     DCMONITOR_OPCUA_URL=f"opc.tcp://127.0.0.1:{free_port()}/dcmonitor",
                     DCMONITOR_OPCUA_CERT_DIR=str(tmp / "opcua"),
                     DCMONITOR_WEBHOOK_RETRY_BASE_S="0.3",
                     DCMONITOR_WEBHOOK_RETRY_MAX_S="0.6").start()  # fmt: skip
    try:
        assert (
            s.http.post("/api/v1/drives", json={"id": "mill1", "name": "Mill 1"}).status_code == 201
        )
        yield s
    finally:
        s.close()


def test_an_admin_adds_a_webhook_tests_it_and_follows_its_deliveries(
    browser: Browser, server: ServeProcess, tmp_path: Path
) -> None:
    receiver = Receiver()
    receiver.mode = "fail"
    page = signed_in(browser, server.admin_token)
    try:
        page.goto(f"{server.url}/#/settings")
        # The plant's connection: the endpoint and the certificate a client will be shown.
        expect(page.locator("#opcua-url")).to_have_text(re.compile(r"^opc\.tcp://127\.0\.0\.1:\d+/dcmonitor$"),
                                                       timeout=TIMEOUT_MS)  # fmt: skip
        thumb = server.http.get("/api/v1/plant").json()["opcua"]["certificate_sha1"]
        assert re.fullmatch(r"([0-9a-f]{2}:){19}[0-9a-f]{2}", thumb)
        expect(page.locator("#opcua-thumbprint")).to_have_text(thumb)
        # A URL that is no URL: the service's refusal, naming the field; nothing added.
        page.fill("#webhook-url", "ftp://somewhere/x")
        page.evaluate(
            "document.querySelector('#webhook-url').type = 'text'"
        )  # past the browser's check
        page.click("#webhook-form button[type=submit]")
        expect(page.locator("#webhook-message")).to_contain_text("url", timeout=TIMEOUT_MS)
        expect(page.locator("#webhooks td.empty")).to_have_text("no webhooks")
        # A good one, for drive mill1 and trips only.
        page.fill("#webhook-url", receiver.url)
        page.fill("#webhook-label", "maintenance")
        page.select_option("#webhook-drive", "mill1")
        page.uncheck("input[name=levels][value=warning]")
        page.uncheck("input[name=levels][value=ok]")
        page.click("#webhook-form button[type=submit]")
        expect(page.locator("#webhook-secret")).to_have_text(
            re.compile(r"^whsec_"), timeout=TIMEOUT_MS
        )
        row = page.locator("#webhooks tbody tr", has_text="maintenance")
        expect(row).to_contain_text("mill1")
        expect(row).to_contain_text("trip")
        hooks = server.http.get("/api/v1/webhooks").json()
        assert [(h["drive_id"], h["levels"]) for h in hooks] == [("mill1", ["trip"])]
        # A test delivery: refused by the receiver at first, retried, then delivered once it
        # recovers; the log shows each step.
        row.locator("button.test").click()
        delivery = page.locator("#deliveries tr.delivery").first
        expect(delivery).to_contain_text("HTTP 500", timeout=TIMEOUT_MS)
        expect(delivery.locator("td.status")).to_have_text("pending")
        receiver.mode = "ok"
        expect(delivery.locator("td.status")).to_have_text("delivered", timeout=TIMEOUT_MS)
        expect(delivery).to_contain_text("HTTP 204")
        attempts = int(delivery.locator("td.attempts").inner_text())
        assert attempts >= 2
        assert len(receiver.requests) == attempts
        assert len({h["idempotency-key"] for h, _, _ in receiver.requests}) == 1
        # Disabled, then deleted.
        row.locator("button.toggle").click()
        expect(row.locator("td").nth(5)).to_have_text("no", timeout=TIMEOUT_MS)
        assert server.http.get("/api/v1/webhooks").json()[0]["enabled"] is False
        row.locator("button.delete").click()
        expect(page.locator("#webhooks td.empty")).to_have_text("no webhooks", timeout=TIMEOUT_MS)
        assert server.http.get("/api/v1/webhooks").json() == []
        assert page.errors == []  # type: ignore[attr-defined]
    finally:
        page.context.close()
        receiver.close()


def test_a_viewer_sees_the_plant_connection_but_no_webhooks(
    browser: Browser, server: ServeProcess
) -> None:
    page = signed_in(browser, server.token("viewer"))
    try:
        page.goto(f"{server.url}/#/settings")
        expect(page.locator("#opcua-url")).to_be_visible(timeout=TIMEOUT_MS)
        expect(page.locator("#webhooks-section")).to_contain_text("Only an admin")
        expect(page.locator("#webhook-form")).to_have_count(0)
        assert page.errors == []  # type: ignore[attr-defined]
    finally:
        page.context.close()
