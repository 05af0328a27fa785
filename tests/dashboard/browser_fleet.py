"""A served fleet for the browser tests: `dcmonitor serve` fed by emulated gateways
streaming simulated thyristor drives in real time; screenshots kept as artifacts."""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from playwright.sync_api import Browser, Page

from dcmonitor.simulation.gateway import DEMO_MOTOR, DemoDrive, GatewayEmulator, demo_fleet
from serving import ServeProcess

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]
#: Screenshots of each run, kept as artifacts (out/ is not committed).
ARTIFACTS = Path(__file__).resolve().parents[2] / "out" / "screenshots"
#: The overheating drive warns this far above ambient, K: reached within seconds.
HOT_DRIVE, HOT_WARNING_RISE_K, HOT_TRIP_RISE_K = "hoist-3", 4.0, 60.0


@dataclass
class Fleet:
    server: ServeProcess
    drives: list[DemoDrive]
    stop: threading.Event

    @property
    def url(self) -> str:
        return self.server.url


def start_fleet(db: Path, n: int) -> Fleet:
    server = ServeProcess(db).start()
    drives = demo_fleet(n)
    if any(d.id == HOT_DRIVE for d in drives):
        limits = {"warning_rise_k": HOT_WARNING_RISE_K, "trip_rise_k": HOT_TRIP_RISE_K}
        r = server.http.post("/api/v1/drives", json={
            "id": HOT_DRIVE, "name": "hoist 3", "motor": DEMO_MOTOR.model_dump(),
            "estimator": {"current_clip_a": 24.9}, "limits": limits})  # fmt: skip
        assert r.status_code == 201, r.text
    stop = threading.Event()
    for k, d in enumerate(drives):
        em = GatewayEmulator(server.url, d, stop, seed=k + 1, token=server.token("gateway", d.id),
                             admin_token=server.admin_token)  # fmt: skip
        threading.Thread(target=em.run, name=f"gw-{d.id}", daemon=True).start()
    return Fleet(server, drives, stop)


def screenshot(page: Page, name: str) -> None:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / f"{name}.png"), full_page=True)


def signed_in(browser: Browser, token: str, **context: Any) -> Page:
    """A fresh page signed in with ``token`` (as the login form leaves it), in a context
    with ``context``'s options (a time zone, a locale); the page's script errors are
    collected in ``page.errors``."""
    context = browser.new_context(**{"viewport": {"width": 1400, "height": 900}, **context})
    context.add_init_script(f"sessionStorage.setItem('dcmonitor.token', {token!r})")
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.errors = errors  # type: ignore[attr-defined]
    return page
