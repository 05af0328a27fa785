"""The dashboard in real headless Chromium against a running service fed by the simulator."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import httpx2 as httpx
import pytest
from browser_fleet import HOT_DRIVE, Fleet, screenshot, start_fleet
from playwright.sync_api import Page, expect

TIMEOUT_MS = 30_000


def _row(page: Page, drive_id: str) -> Any:
    return page.locator(f'#fleet tbody tr[data-drive-id="{drive_id}"]')


def test_fleet_page_lists_the_drives_and_updates_live(page: Page, fleet: Fleet) -> None:
    page.goto(fleet.url + "/")
    rows = page.locator("#fleet tbody tr")
    expect(rows).to_have_count(len(fleet.drives), timeout=TIMEOUT_MS)
    ids = set(rows.evaluate_all("rs => rs.map(r => r.dataset.driveId)"))
    assert ids == {d.id for d in fleet.drives}
    expect(page.locator("#connection")).to_have_attribute("data-state", "live")
    # A running and a stopped drive, told apart from their estimates.
    expect(_row(page, "mill-1").locator(".state")).to_have_text("running", timeout=TIMEOUT_MS)
    expect(_row(page, "pump-4").locator(".state")).to_have_text("stopped", timeout=TIMEOUT_MS)
    # Names are text, with units on every figure.
    assert _row(page, "mill-1").locator("td.name a").text_content() == "mill 1"
    temp = _row(page, "mill-1").locator("td.temp .value")
    expect(temp).to_have_text(_re(r"^-?\d+\.\d °C$"), timeout=TIMEOUT_MS)
    first = page.evaluate("window.__dcmonitorFleetStats.lastT")
    page.wait_for_function(f"window.__dcmonitorFleetStats.lastT > {first} + 1",
                           timeout=TIMEOUT_MS)  # fmt: skip
    # Least headroom first: the hoist's trip is 60 K above ambient, the others' 105 K.
    page.wait_for_function(
        "document.querySelector('#fleet tbody tr').dataset.driveId === 'hoist-3'",
        timeout=TIMEOUT_MS,
    )
    screenshot(page, "fleet")


def test_drive_charts_gain_points_and_show_the_waveform(page: Page, fleet: Fleet) -> None:
    page.goto(fleet.url + "/#/drive/mill-1")
    expect(page.locator("h1")).to_have_text("mill 1", timeout=TIMEOUT_MS)
    count = "document.getElementById('chart-temperature').data[0].x.length"
    page.wait_for_function(f"{count} > 0", timeout=TIMEOUT_MS)
    before = page.evaluate(count)
    page.wait_for_function(f"{count} >= {before} + 3", timeout=TIMEOUT_MS)
    speed = page.evaluate("document.getElementById('chart-speed').data[0].y.slice(-1)[0]")
    assert 60.0 < speed < 110.0  # rad/s: the mill runs at 86 rad/s
    limits = page.evaluate(
        "document.getElementById('chart-current').data.map(t => t.y.slice(-1)[0])"
    )
    cont, s600, s60, rms = limits
    assert 0 < cont <= s600 <= s60 and rms > 0  # A: the bands are ordered
    page.wait_for_function(
        "(document.getElementById('chart-waveform').data || []).length === 3"
        " && document.getElementById('chart-waveform').data[1].y.length >= 100",
        timeout=TIMEOUT_MS,
    )
    wave = page.evaluate(
        "document.getElementById('chart-waveform').data.map(t => [t.name, t.y.length])"
    )
    assert [w[0] for w in wave] == ["ia measured (A)", "ia estimated (A)", "va measured (V)"]
    expect(page.locator("#card-speed")).to_have_text(_re(r"rad/s$"))
    screenshot(page, "drive")


def test_temperature_is_drawn_in_its_two_sigma_band_with_its_spread_shown(
    page: Page, fleet: Fleet
) -> None:
    """The band is the estimate ± 2 standard deviations, live and from history; the card
    reads "± x.x K", the fleet's temperature cell has it as its tooltip."""
    page.goto(fleet.url + "/#/drive/mill-1")
    expect(page.locator("#card-temperature-sd")).to_have_text(
        _re(r"^± \d+\.\d K \(1σ\)$"), timeout=TIMEOUT_MS
    )
    traces = "document.getElementById('chart-temperature').data"
    page.wait_for_function(f"{traces}[1].y.filter(v => v !== null).length >= 3",
                           timeout=TIMEOUT_MS)  # fmt: skip
    api = "/api/v1/drives/mill-1/estimate"
    before = fleet.server.http.get(api).json()
    # Until the chart has drawn a live point at least as new (x: epoch s).
    page.wait_for_function(
        f"(() => {{ const x = {traces}[2].x; return x[x.length - 1] >= {before['t']} - 1e-3; }})()",
        timeout=TIMEOUT_MS,
    )
    names, lo, hi, obs, model = page.evaluate(
        f"(() => {{ const d = {traces};"
        " return [d.map(t => t.name), d[0].y, d[1].y, d[2].y, d[3].y]; })()"
    )
    card = page.locator("#card-temperature-sd").text_content() or ""  # as new as the chart
    assert names[1] == "±2σ of the estimate (°C)" and names[0] == "−2σ (°C)"
    assert len(lo) == len(hi) == len(obs) == len(model)
    widths = []
    for a, b, o, m in zip(lo, hi, obs, model, strict=True):
        mid = o if o is not None else m
        assert a is not None and b is not None and mid is not None
        assert b - mid == pytest.approx(mid - a, abs=1e-9)  # centred on the estimate
        widths.append((b - a) / 4)  # one standard deviation, K
    assert all(w > 0 for w in widths)
    # The newest point is a live estimate between the two read from the API: its band is
    # 2 x its temperature_sd_k, which shrinks (or holds) while the mill runs.
    after = fleet.server.http.get(api).json()
    sd_range = sorted((before["temperature_sd_k"], after["temperature_sd_k"]))
    # K: below the initial hypot(10 K of the filter, 12.5 K of the datasheet's 5 % on Ra0),
    # for current flows and the filter's own part shrinks.
    assert 0 < sd_range[0] and sd_range[1] < 16.0
    assert 0.99 * sd_range[0] <= widths[-1] <= 1.01 * sd_range[1]
    assert sd_range[0] - 0.06 <= float(card.split()[1]) <= sd_range[1] + 0.06
    # The history chart of the temperature: the mean ± 2σ, beside the min-max band.
    page.wait_for_function("(document.getElementById('chart-history').data || []).length === 5",
                           timeout=TIMEOUT_MS)  # fmt: skip
    hist = page.evaluate("document.getElementById('chart-history').data.map(t => [t.name, t.y])")
    assert hist[4][0] == "mean ±2σ of the estimate (°C)"
    assert all(lo < m < hi for lo, m, hi in zip(hist[3][1], hist[2][1], hist[4][1], strict=True))
    page.goto(fleet.url + "/")
    expect(_row(page, "mill-1").locator("td.temp")).to_have_attribute(
        "title", _re(r"^± \d+\.\d K: one standard deviation of the estimate"), timeout=TIMEOUT_MS
    )


def test_overheating_drive_warns_on_both_pages_and_is_acknowledged(
    page: Page, fleet: Fleet
) -> None:
    page.goto(fleet.url + "/")
    row = _row(page, HOT_DRIVE)
    expect(row.locator(".badge", has_text="temperature warning")).to_be_visible(timeout=60_000)
    assert row.get_attribute("data-alarm") in ("warning", "trip")
    page.locator("#filter").select_option("alarm")
    shown = page.locator("#fleet tbody tr").evaluate_all(
        "rs => rs.map(r => [r.dataset.driveId, r.dataset.alarm,"
        " r.querySelectorAll('.badge').length])"
    )
    assert HOT_DRIVE in [s[0] for s in shown]
    assert all(level != "ok" or badges > 0 for _, level, badges in shown)

    page.goto(fleet.url + f"/#/drive/{HOT_DRIVE}")
    expect(page.locator("#drive-alarm")).to_have_attribute(
        "data-level", _re("warning|trip"), timeout=TIMEOUT_MS
    )
    alarm_row = page.locator("#alarm-list tbody tr", has_text="temperature warning").first
    expect(alarm_row).to_be_visible(timeout=TIMEOUT_MS)
    page.locator("#ack-by").fill("shift lead")
    alarm_row.locator("button.ack").click()
    expect(page.locator("#alarm-list td.acked-by", has_text="shift lead").first).to_be_visible(
        timeout=TIMEOUT_MS
    )
    alarms = fleet.server.http.get("/api/v1/alarms", params={"drive_id": HOT_DRIVE}).json()
    temp = [a for a in alarms if a["kind"] == "temperature"]
    assert temp and temp[0]["acked_by"] == "shift lead" and temp[0]["acked_at"] > 0
    page.goto(fleet.url + "/")
    expect(_row(page, HOT_DRIVE).locator(".badge.acked", has_text="temperature")).to_be_visible(
        timeout=TIMEOUT_MS
    )


def test_a_drive_without_an_estimate_yet_takes_its_active_alarms_level(
    page: Page, fleet: Fleet
) -> None:
    """The page may hold the drives and their active alarms before the live socket's first
    estimates: the row is then at its alarms' level, never "ok" beside a warning badge."""
    alarms = {"drive_id": HOT_DRIVE, "active": "true"}
    deadline = time.monotonic() + 60
    while not fleet.server.http.get("/api/v1/alarms", params=alarms).json():
        assert time.monotonic() < deadline, "the hot drive raised no alarm"
        time.sleep(0.5)
    held: list[Any] = []
    page.route_web_socket("**/live*", lambda ws: held.append(ws))  # open; no estimate comes
    page.goto(fleet.url + "/")
    row = _row(page, HOT_DRIVE)
    expect(row.locator(".badge", has_text="temperature")).to_be_visible(timeout=TIMEOUT_MS)
    assert held, "the page's live socket was not the one held"
    assert row.get_attribute("data-alarm") in ("warning", "trip")
    assert row.locator("td.temp .value").text_content() == "—"  # no estimate: none shown
    expect(page.locator(".summary")).to_have_text(_re(r"^\d+ drives, [1-9]\d* in alarm$"))
    # The drive's page, its estimate not loaded either (the page takes a null body as it
    # takes the 404 of a drive without one, whose console error this page would fail on):
    # its level is its active alarms'.
    page.route(f"**/api/v1/drives/{HOT_DRIVE}/estimate", lambda r: r.fulfill(json=None))
    page.goto(fleet.url + f"/#/drive/{HOT_DRIVE}")
    expect(page.locator("#alarm-list tbody tr.active").first).to_be_visible(timeout=TIMEOUT_MS)
    expect(page.locator("#drive-alarm")).to_have_attribute("data-level", _re("^(warning|trip)$"))


def test_history_picker_loads_downsampled_data_and_zoom_requeries(page: Page, fleet: Fleet) -> None:
    page.goto(fleet.url + "/#/drive/mill-1")
    chart = page.locator("#chart-history")
    expect(chart).to_have_attribute("data-buckets", _re(r"^[1-9]\d*$"), timeout=TIMEOUT_MS)
    with page.expect_response(lambda r: "/history?" in r.url) as info:
        page.locator('button[data-range="8 h"]').click()
    query = httpx.URL(info.value.url).params
    assert float(query["end"]) - float(query["start"]) == pytest.approx(8 * 3600, abs=5)
    assert int(query["max_points"]) <= 2000  # never more than a few thousand to the browser
    body = info.value.json()
    assert 0 < len(body["t"]) <= int(query["max_points"])
    data = page.evaluate(
        "(() => { const d = document.getElementById('chart-history').data;"
        " return [d[0].y, d[2].y, d[1].y]; })()"
    )
    lo, mean, hi = data
    assert len(mean) == len(body["t"])
    assert all(a <= m <= b for a, m, b in zip(lo, mean, hi, strict=True))
    # Zooming into the last 20 s asks the server again, for that span only.
    with page.expect_response(lambda r: "/history?" in r.url) as zoom:
        page.evaluate("""() => {
          const now = Date.now() / 1000;  // the axis is in epoch s
          Plotly.relayout('chart-history', {'xaxis.range': [now - 20, now]});
        }""")
    zq = httpx.URL(zoom.value.url).params
    assert float(zq["end"]) - float(zq["start"]) == pytest.approx(20.0, abs=2.0)
    assert abs(float(zq["end"]) - time.time()) < 10


def test_browser_modules_derive_state_headroom_and_units(page: Page, fleet: Fleet) -> None:
    """The pure modules, run in the browser that runs them for real."""
    page.goto(fleet.url + "/")
    got = page.evaluate("""async () => {
      const m = await import('/js/model.js');
      const f = await import('/js/format.js');
      const drive = (id, trip) => ({ id, name: id, ambient_c: 20,
        limits: { warning_rise_k: 50, trip_rise_k: trip },
        estimator: { observable_current_a: 0.1 } });
      // current_a is the last sample's: zero between conduction pulses of a loaded drive
      const est = (rise, current, speed, t) => ({ temperature_rise_k: rise, current_a: 0,
        current_rms_a: current, speed_rad_s: speed, t, alarm: rise > 50 ? 'warning' : 'ok' });
      const drives = [drive('a', 105), drive('b', 60), drive('c', 105)];
      const ests = new Map([['a', est(30, 5, 80, 1000)], ['b', est(20, 0, 0, 1000)],
                            ['c', est(70, 9, 50, 1000)]]);
      const order = m.fleetRows(drives, ests, [], {}).map(r => r.drive.id);
      const alarmed = m.fleetRows(drives, ests, [], { filter: 'alarm' }).map(r => r.drive.id);
      // Until a drive's first estimate arrives its level is its active alarms' worst.
      const active = [{ drive_id: 'a', level: 'warning' }, { drive_id: 'a', level: 'trip' },
                      { drive_id: 'b', level: 'warning' }];
      const levels = m.fleetRows(drives, new Map([['b', est(20, 0, 0, 1000)]]), active, {})
        .map(r => [r.drive.id, r.level]);
      const t = Math.floor(Date.now() / 1000) + 0.25;
      // 10 s old on arrival by the service's clock, 4 s later by the browser's: 14 s old.
      const age = new m.EstimateAge({ t: 1000 }, 1010, 50000).now(54000) - 1000;
      return { order, alarmed, age, levels,
        states: [m.driveState(drives[0], ests.get('a'), 1005),
                 m.driveState(drives[1], ests.get('b'), 1005),
                 m.driveState(drives[0], ests.get('a'), 1100),
                 m.driveState(drives[0], null, 1000)],
        roundTrip: f.datetimeLocalToEpoch(f.localIso(t)) - t,
        units: [f.degC(61.04), f.duration(75), f.duration(600), f.duration(null), f.amps(NaN)] };
    }""")
    assert got["order"] == ["c", "b", "a"]  # headroom 35 K, 40 K, 75 K
    assert got["alarmed"] == ["c"]
    # a: no estimate yet, two alarms; b: the estimate's level (newer than the alarm list)
    assert sorted(got["levels"]) == [["a", "trip"], ["b", "ok"], ["c", "ok"]]
    assert got["states"] == ["running", "stopped", "no data", "no data"]
    assert got["age"] == 14
    assert abs(got["roundTrip"]) < 1e-3
    assert got["units"] == ["61.0 °C", "75 s", "10 min", "∞", "— A"]


def test_live_updates_resume_after_a_server_restart(page: Page, tmp_path: Path) -> None:
    f = start_fleet(tmp_path / "restart.db", 2)
    try:
        page.goto(f.url + "/")  # no token in this session: the sign-in form, signed in as a viewer
        page.locator("#token").fill(f.server.token("viewer"))
        page.get_by_role("button", name="Sign in").click()
        expect(page.locator("#role")).to_have_attribute("data-role", "viewer")
        expect(page.locator("#fleet tbody tr")).to_have_count(2, timeout=TIMEOUT_MS)
        page.wait_for_function("window.__dcmonitorFleetStats.lastT > 0", timeout=TIMEOUT_MS)
        f.server.stop()
        expect(page.locator("#connection")).to_have_attribute(
            "data-state", "reconnecting", timeout=TIMEOUT_MS
        )
        expect(page.locator("#connection")).to_contain_text("connection lost")
        screenshot(page, "fleet-reconnecting")
        restarted = time.time()
        f.server.start()
        expect(page.locator("#connection")).to_have_attribute("data-state", "live",
                                                              timeout=TIMEOUT_MS)  # fmt: skip
        # Estimates computed after the restart arrive (the gateways retried, too).
        page.wait_for_function(f"window.__dcmonitorFleetStats.lastT > {restarted}",
                               timeout=TIMEOUT_MS)  # fmt: skip
    finally:
        f.stop.set()
        f.server.close()


def _re(pattern: str) -> Any:
    import re

    return re.compile(pattern)


def test_configuration_is_edited_in_place_and_refusals_name_the_field(
    page: Page, fleet: Fleet
) -> None:
    page.goto(fleet.url + "/#/drive/conveyor-6")
    warning = page.locator('input[name="limits.warning_rise_k"]')
    expect(warning).to_have_value("80", timeout=TIMEOUT_MS)
    expect(warning).to_be_disabled()
    page.get_by_role("button", name="Edit").click()
    warning.fill("120")  # above trip (105 K): the API refuses it
    page.get_by_role("button", name="Save").click()
    message = page.locator("form.config .message")
    expect(message).to_contain_text("not saved", timeout=TIMEOUT_MS)
    expect(message).to_contain_text("trip_rise_k")
    drive = fleet.server.http.get("/api/v1/drives/conveyor-6").json()
    assert drive["limits"]["warning_rise_k"] == 80.0  # nothing changed
    warning.fill("75")
    page.locator('input[name="ambient_c"]').fill("25")
    page.get_by_role("button", name="Save").click()
    expect(message).to_contain_text("saved", timeout=TIMEOUT_MS)
    drive = fleet.server.http.get("/api/v1/drives/conveyor-6").json()
    assert drive["limits"] == {"warning_rise_k": 75.0, "trip_rise_k": 105.0}
    assert drive["ambient_c"] == 25.0
    # The warning line of the temperature chart moved with it: 25 degC + 75 K.
    page.wait_for_function(
        "document.getElementById('chart-temperature').layout.shapes[0].y0 === 100",
        timeout=TIMEOUT_MS,
    )


def test_sign_in_is_required_and_rights_follow_the_role(page: Page, tmp_path: Path) -> None:
    f = start_fleet(tmp_path / "signin.db", 1)
    try:
        page.goto(f.url + "/")
        expect(page.locator("form.login")).to_be_visible(timeout=TIMEOUT_MS)
        assert page.locator("#fleet").count() == 0  # nothing is shown without a token
        page.locator("#token").fill("dcm_00000000_not-a-token")
        page.get_by_role("button", name="Sign in").click()
        expect(page.locator("#login-message")).to_contain_text("unknown or revoked token")
        viewer = f.server.token("viewer")
        page.locator("#token").fill(viewer)
        page.get_by_role("button", name="Sign in").click()
        page.goto(f.url + "/#/drive/mill-1")
        expect(page.locator("h1")).to_have_text("mill 1", timeout=TIMEOUT_MS)
        # A viewer reads the configuration and may acknowledge, but not edit.
        expect(page.locator("form.config")).to_contain_text("read only")
        assert page.get_by_role("button", name="Edit").count() == 0
        expect(page.locator("#ack-by")).to_be_visible()
        # Revoking the token signs the browser out at its next request.
        viewer_id = viewer.split("_")[1]
        import subprocess  # noqa: E401
        import sys

        subprocess.run([str(Path(sys.executable).parent / "dcmonitor"), "token", "revoke",
                        viewer_id], env=f.server.env, check=True, capture_output=True)  # fmt: skip
        time.sleep(1.2)  # the service trusts a checked token for 1 s
        # Any next request (the page's own timers may come first) ends in the sign-in form.
        page.evaluate("window.dispatchEvent(new HashChangeEvent('hashchange'))")
        expect(page.locator("form.login")).to_be_visible(timeout=TIMEOUT_MS)
    finally:
        f.stop.set()
        f.server.close()
