"""Readings that mean what they say, in Debian's Chromium: a motor above trip is said to be,
with how long it must cool, instead of a short-time current; the current card shows the
RMS and the mean current, not the filter's instantaneous one; every figure has its
definition as a tooltip."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import pytest
from browser_fleet import signed_in
from playwright.sync_api import Browser, expect

from dcmonitor.simulation.gateway import DEMO_MOTOR
from dcmonitor.simulation.ripple_plant import synthetic_run
from serving import ServeProcess

TIMEOUT_MS = 30_000


@pytest.fixture
def hot(tmp_path: Path) -> Iterator[ServeProcess]:
    """A drive of the demo's fast-heating motor, past a low trip rise."""
    s = ServeProcess(tmp_path / "hot.db").start()
    try:
        limits = {"warning_rise_k": 0.5, "trip_rise_k": 1.0}
        r = s.http.post("/api/v1/drives", json={"id": "hot", "motor": DEMO_MOTOR.model_dump(),
                                                "limits": limits})  # fmt: skip
        assert r.status_code == 201, r.text
        run = synthetic_run(DEMO_MOTOR, 40.0, noise_seed=9)
        for seq in range(40):
            assert s.http.post("/api/v1/drives/hot/samples", json=run.batch(seq)).status_code == 200
        yield s
    finally:
        s.close()


def test_above_trip_reads_as_such_and_the_current_as_rms_and_mean(
    browser: Browser, hot: ServeProcess
) -> None:
    est = hot.http.get("/api/v1/drives/hot/estimate").json()
    above, cool = est["limits"]["above_trip_k"], est["limits"]["cooling_time_s"]
    assert above is not None and above > 0 and cool > 0  # the motor is past its trip rise
    page = signed_in(browser, hot.admin_token)
    try:
        page.goto(f"{hot.url}/#/drive/hot")
        short = page.locator("#card-short").locator("xpath=..")  # the card: value and note
        expect(short).to_contain_text(f"above trip by {above:.1f} K", timeout=TIMEOUT_MS)
        text = short.text_content() or ""
        m = re.search(r"cool for ≥ ([\d.]+) (s|min|h) at zero current", text)
        assert m, text
        shown = float(m.group(1)) * {"s": 1, "min": 60, "h": 3600}[m.group(2)]
        assert shown == pytest.approx(cool, rel=0.05, abs=30.0)
        assert " for 60 s" not in text  # no short-time current to act on
        expect(page.locator("#card-ttl")).to_have_text("above trip")
        current = page.locator("#card-current").locator("xpath=..")
        expect(current).to_contain_text(f"mean {est['current_mean_a']:.1f} A")
        assert "filtered" not in (current.text_content() or "")
        for card in ("temperature", "speed", "current", "continuous", "short", "ttl"):
            title = page.locator(f"#card-{card}").locator("xpath=..").get_attribute("title")
            assert title and re.search(r"(°C|K|A|rad/s|s)\b", title), (card, title)
        # The fleet page says it too.
        page.goto(f"{hot.url}/#/")
        expect(page.locator("#fleet")).to_contain_text(f"above trip by {above:.1f} K",
                                                       timeout=TIMEOUT_MS)  # fmt: skip
        assert page.errors == []  # type: ignore[attr-defined]
    finally:
        page.context.close()
