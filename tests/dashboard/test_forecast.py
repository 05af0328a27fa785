"""The duty forecast on a drive's page, in Debian's Chromium: its figures are the API answer
the page received, and its projection is drawn dotted on the temperature chart."""

from __future__ import annotations

import re

import pytest
from browser_fleet import HOT_DRIVE, Fleet
from playwright.sync_api import Page, expect

TIMEOUT_MS = 30_000


def minutes_or_seconds(text: str) -> float:
    """A duration as the page writes it ("42 s", "7 min", "3.5 h", "∞"), s."""
    if text == "∞":
        return float("inf")
    m = re.fullmatch(r"([\d.]+) (s|min|h)", text)
    assert m, text
    return float(m.group(1)) * {"s": 1, "min": 60, "h": 3600}[m.group(2)]


def test_the_forecast_shows_the_apis_numbers_and_draws_its_projection(
    page: Page, fleet: Fleet
) -> None:
    with page.expect_response(re.compile(r"/forecast\?window_s=600$"), timeout=TIMEOUT_MS) as got:
        page.goto(f"{fleet.url}/#/drive/{HOT_DRIVE}")
    resp = got.value
    if resp.status == 404:  # not two history rows yet: the page says so, and retries
        expect(page.locator("#forecast-info")).to_contain_text("no forecast yet")
        with page.expect_response(re.compile(r"/forecast\?window_s=1200$"),
                                  timeout=TIMEOUT_MS) as got:  # fmt: skip
            page.select_option("#forecast-window", "1200")
        resp = got.value
    assert resp.status == 200, resp.text()
    f = resp.json()
    peak = page.locator("#forecast-peak")
    expect(peak).to_have_text(re.compile(r"^-?\d+\.\d °C$"), timeout=TIMEOUT_MS)
    assert float((peak.text_content() or "").split()[0]) == pytest.approx(
        f["cycle_peak_c"], abs=0.051
    )
    for fig, key in (
        ("#forecast-trip", "time_to_trip_s"),
        ("#forecast-warning", "time_to_warning_s"),
    ):
        text = page.locator(fig).text_content() or ""
        want = f[key]
        if want == 0:
            assert text.startswith("above")
        elif want is None:
            assert text == "∞"
        else:
            shown = minutes_or_seconds(text)
            assert shown == pytest.approx(want, rel=0.05, abs=30.0 if want >= 90 else 0.51)
    margin = page.locator("#forecast-margin").text_content() or ""
    pct = 100 * (f["duty_scale_limit"] - 1)
    assert ("grow" in margin) == (pct >= 0)
    assert str(round(abs(pct))) in margin if pct < 900 else "tenfold or more" in margin
    # The projection: the forecast trace holds the trajectory's first stretch, point by point.
    drawn = page.evaluate(
        "(() => { const d = document.getElementById('chart-temperature').data;"
        " const t = d.find(x => x.name === 'forecast at the recent duty (°C)');"
        " return t ? [t.x, t.y] : null; })()"
    )
    assert drawn is not None
    xs, ys = drawn
    assert len(xs) >= 2
    assert ys == f["trajectory"]["temperature_c"][: len(ys)]
    assert xs == f["trajectory"]["t"][: len(xs)]  # epoch s, as the API gives them
    assert ys[0] == pytest.approx(f["temperature_c"])
    # The hoist overheats: its duty, repeated, goes past trip, and it is drawn past it.
    assert f["cycle_peak_rise_k"] is None or f["cycle_peak_rise_k"] > f["warning_rise_k"]


def test_the_fleet_page_has_each_drives_forecast_at_its_recent_duty(
    page: Page, fleet: Fleet
) -> None:
    with page.expect_response(re.compile(r"/api/v1/forecasts\?window_s=600$"),
                              timeout=TIMEOUT_MS) as got:  # fmt: skip
        page.goto(f"{fleet.url}/#/")
    answer = {f["drive_id"]: f for f in got.value.json()}
    assert answer, "no forecast for any drive"
    for drive_id, f in answer.items():
        cell = page.locator(f"#fleet tr[data-drive-id='{drive_id}'] td.duty")
        ttt = f["time_to_trip_s"]
        want = "safe" if ttt is None else "above trip" if ttt == 0 else "trip in"
        expect(cell).to_contain_text(want, timeout=TIMEOUT_MS)
        pct = 100 * (f["duty_scale_limit"] - 1)
        if f["duty_scale_limit"] < 10:
            expect(cell).to_contain_text(f"{abs(pct):.0f} %")
        else:  # a drive nearly at rest
            expect(cell).to_contain_text("tenfold or more")
