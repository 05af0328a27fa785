"""Time axes across the autumn clock change, in a browser in Europe/Berlin: the history
chart's points stay in order through the repeated hour, its ticks read the local time with
the zone, and a zoom dragged between two ticks asks the server for exactly that span."""

from __future__ import annotations

import datetime as dt
import re
from collections.abc import Iterator
from typing import Any
from zoneinfo import ZoneInfo

import httpx2 as httpx
import pytest
from browser_fleet import screenshot, signed_in
from playwright.sync_api import Browser, Page, expect

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.ripple_plant import synthetic_run
from serving import ServeProcess

TIMEOUT_MS = 30_000
BERLIN = ZoneInfo("Europe/Berlin")
DRIVE = "dst-1"
#: Samples from 5 min before the change to 5 min after it, s.
HALF_SPAN_S = 300.0


def last_eu_change(month: int, before: dt.datetime) -> float:
    """The latest EU clock change of ``month`` (3: summer time starts, Berlin's 02:00 CET
    becomes 03:00 CEST; 10: it ends, 03:00 CEST becomes 02:00 CET) before ``before``: the
    last Sunday of the month, 01:00 UTC, epoch s."""
    for year in (before.year, before.year - 1):
        last_day = dt.datetime(year, month, 31, 1, tzinfo=dt.UTC)
        change = last_day - dt.timedelta(days=(last_day.weekday() + 1) % 7)
        if change < before:
            return change.timestamp()
    raise AssertionError("unreachable: last year's change is always past")


def last_autumn_change(now: dt.datetime) -> float:
    """The latest end of summer time with the whole served span before ``now``."""
    return last_eu_change(10, now - dt.timedelta(seconds=2 * HALF_SPAN_S))


def berlin(t: float) -> dt.datetime:
    return dt.datetime.fromtimestamp(t, BERLIN)


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[ServeProcess, float]]:
    """A server holding 10 min of a drive's history around the last autumn change (kept
    longer than the default 30 days, since the change may be a year back)."""
    change = last_autumn_change(dt.datetime.now(dt.UTC))
    server = ServeProcess(tmp_path_factory.mktemp("dst") / "dst.db",
                          DCMONITOR_HISTORY_RETENTION_DAYS="800").start()  # fmt: skip
    try:
        assert server.http.post("/api/v1/drives", json={"id": DRIVE}).status_code == 201
        run = synthetic_run(MotorParameters(), 2 * HALF_SPAN_S, noise_seed=4)
        for seq in range(int(2 * HALF_SPAN_S)):
            r = server.http.post(f"/api/v1/drives/{DRIVE}/samples",
                                 json=run.batch(seq, t0_s=change - HALF_SPAN_S))  # fmt: skip
            assert r.status_code == 200, r.text
        yield server, change
    finally:
        server.close()


@pytest.fixture
def berlin_page(browser: Browser, served: tuple[ServeProcess, float]) -> Iterator[Page]:
    """A page of a browser set to Berlin's zone and a 24-hour English locale."""
    page = signed_in(browser, served[0].admin_token, timezone_id="Europe/Berlin", locale="en-GB")
    try:
        yield page
    finally:
        page.context.close()
    assert page.errors == []  # type: ignore[attr-defined]


def _chart(page: Page) -> dict[str, Any]:
    return page.evaluate("""() => { const el = document.getElementById('chart-history');
      const mean = el.data.find(d => d.name && d.name.startsWith('mean ('));
      return { x: mean.x, tickvals: el.layout.xaxis.tickvals, ticktext: el.layout.xaxis.ticktext,
               range: el.layout.xaxis.range }; }""")


def _assert_ticks_read_berlin_time(chart: dict[str, Any]) -> None:
    vals, texts = chart["tickvals"], chart["ticktext"]
    assert len(vals) >= 3 and len(vals) == len(texts)
    assert all(a < b for a, b in zip(vals, vals[1:], strict=False))  # left to right in time
    for t, text in zip(vals, texts, strict=True):
        local = berlin(t)
        assert text.startswith(f"{local:%H:%M} {local.tzname()}"), (t, text)


def test_history_across_the_autumn_change_keeps_order_and_zooms_to_the_dragged_span(
    berlin_page: Page, served: tuple[ServeProcess, float]
) -> None:
    page, (_, change) = berlin_page, served
    before, after = berlin(change - 1), berlin(change)
    assert (before.tzname(), after.tzname()) == ("CEST", "CET")  # 02:59:59 CEST, 02:00 CET
    page.goto(f"{served[0].url}/#/drive/{DRIVE}")
    expect(page.locator("#chart-history")).to_have_attribute("data-buckets", re.compile(r"^\d+$"),
                                                             timeout=TIMEOUT_MS)  # fmt: skip
    # A custom span from 02:40 (the first, CEST) to 03:05 (CET) local: 85 min, not 25.
    start, end = change - 20 * 60, change + 65 * 60
    page.locator("#history-from").fill(f"{berlin(start):%Y-%m-%dT%H:%M}")
    page.locator("#history-to").fill(f"{berlin(end):%Y-%m-%dT%H:%M}")
    with page.expect_response(lambda r: "/history?" in r.url) as got:
        page.locator('button[data-range="custom"]').click()
    q = httpx.URL(got.value.url).params
    assert (float(q["start"]), float(q["end"])) == (start, end)
    body = got.value.json()
    page.wait_for_function(
        f"document.getElementById('chart-history').layout.xaxis.range[0] === {start}"
    )
    chart = _chart(page)
    # The points are the server's instants, in order through the repeated hour.
    assert chart["x"] == body["t"] and len(body["t"]) >= 100  # 10 min in ~4 s buckets
    assert all(a < b for a, b in zip(chart["x"], chart["x"][1:], strict=False))
    assert chart["x"][0] < change < chart["x"][-1]
    _assert_ticks_read_berlin_time(chart)
    # A point's hover label reads its local time with the zone: the first after the change.
    k = next(i for i, t in enumerate(chart["x"]) if t >= change)
    label = page.evaluate(f"""() => {{ const el = document.getElementById('chart-history');
      const c = el.data.findIndex(d => d.name && d.name.startsWith('mean ('));
      Plotly.Fx.hover(el, [{{ curveNumber: c, pointNumber: {k} }}]);
      return el.querySelector('.hoverlayer .hovertext').textContent; }}""")
    assert f"{berlin(chart['x'][k]):%H:%M:%S} CET" in label
    repeated = [text.split("<br>")[0] for text in chart["ticktext"] if text.startswith("02:45")]
    assert repeated == ["02:45 CEST", "02:45 CET"]  # the repeated hour, shown twice
    screenshot(page, "history-autumn-change")
    # Drag a zoom from the tick "02:45 CEST" to the tick "02:15 CET", as a user would.
    a = _tick_x(page, "02:45 CEST")
    b = _tick_x(page, "02:15 CET")
    plot = page.locator("#chart-history .nsewdrag").first.bounding_box()
    assert plot is not None
    y = plot["y"] + plot["height"] / 2
    with page.expect_response(lambda r: "/history?" in r.url) as zoom:
        page.mouse.move(a, y)
        page.mouse.down()
        page.mouse.move((a + b) / 2, y, steps=5)
        page.mouse.move(b, y, steps=5)
        page.mouse.up()
    zq = httpx.URL(zoom.value.url).params
    want_start = berlin_instant(change, "02:45", "CEST")
    want_end = berlin_instant(change, "02:15", "CET")
    assert want_end - want_start == 30 * 60  # half an hour, across the change
    px_s = (end - start) / plot["width"]  # one pixel of the drag, s
    assert float(zq["start"]) == pytest.approx(want_start, abs=2 * px_s)
    assert float(zq["end"]) == pytest.approx(want_end, abs=2 * px_s)
    zbody = zoom.value.json()
    # Until the zoomed span's buckets are drawn (the range moves with the drag already).
    page.wait_for_function(
        "(t0) => { const el = document.getElementById('chart-history');"
        " const m = el.data.find(d => d.name && d.name.startsWith('mean ('));"
        " return m && m.x[0] === t0 && el.layout.xaxis.tickvals.length > 0; }",
        arg=zbody["t"][0],
    )
    zoomed = _chart(page)
    assert zoomed["x"] == zbody["t"]
    assert all(a < b for a, b in zip(zoomed["x"], zoomed["x"][1:], strict=False))
    _assert_ticks_read_berlin_time(zoomed)


def berlin_instant(change: float, hh_mm: str, zone: str) -> float:
    """The instant near ``change`` that Berlin reads as ``hh_mm`` in ``zone``, epoch s."""
    for k in range(-3 * 60, 3 * 60):
        t = change + 60 * k
        local = berlin(t)
        if f"{local:%H:%M}" == hh_mm and local.tzname() == zone:
            return t
    raise AssertionError(f"no {hh_mm} {zone} near the change")


def _tick_x(page: Page, label: str) -> float:
    """The x of the history chart's tick reading ``label``, in page pixels."""
    ticks = page.locator("#chart-history .xtick text")
    for k in range(ticks.count()):
        tick = ticks.nth(k)
        if (tick.text_content() or "").startswith(label):
            box = tick.bounding_box()
            assert box is not None
            return box["x"] + box["width"] / 2
    raise AssertionError(f"no tick {label!r}")


def test_ticks_skip_the_spring_gap_and_fall_on_local_midnights(
    berlin_page: Page, served: tuple[ServeProcess, float]
) -> None:
    """The tick module, run in the Berlin browser: round local times however the offset
    changes in the span."""
    page, (server, autumn) = berlin_page, served
    spring = last_eu_change(3, dt.datetime.now(dt.UTC))
    page.goto(server.url + "/")
    got = page.evaluate(f"""async () => {{
      const m = await import('/js/timeaxis.js');
      return [m.timeTicks({spring} - 3600, {spring} + 3600),
              m.timeTicks({autumn} - 3600, {autumn} + 3600),
              m.timeTicks({autumn} - 20 * 86400, {autumn} + 20 * 86400),
              m.timeTicks({autumn} - 40, {autumn} + 40),
              m.timeTicks({autumn} - 365 * 86400, {autumn} + 365 * 86400)]; }}""")
    spring_ticks, autumn_ticks, month, seconds, years = got
    for ticks in (spring_ticks, autumn_ticks):
        vals = ticks["tickvals"]
        # 15 min apart in real time across either change: no hour lost, none doubled up.
        assert [b - a for a, b in zip(vals, vals[1:], strict=False)] == [900.0] * (len(vals) - 1)
        assert len(vals) == 9
        _assert_ticks_read_berlin_time(ticks)
    assert not any(text.startswith("02:") for text in spring_ticks["ticktext"])  # skipped
    assert sum(text.startswith("02:00") for text in autumn_ticks["ticktext"]) == 2  # repeated
    # Week ticks fall on Berlin's Monday midnights, a week apart give or take the hour.
    days = month["tickvals"]
    assert len(days) >= 4
    assert all(berlin(t).time() == dt.time(0, 0) and berlin(t).weekday() == 0 for t in days)
    assert {b - a for a, b in zip(days, days[1:], strict=False)} <= {
        7 * 86400.0 + d for d in (-3600.0, 0.0, 3600.0)
    }
    assert str(berlin(days[0]).year) in month["ticktext"][0]  # the year on the first
    # Two years: the first of every third month, at Berlin's midnight, read "Jan 2026" etc.
    quarters = years["tickvals"]
    assert len(quarters) == 8
    for t, text in zip(quarters, years["ticktext"], strict=True):
        local = berlin(t)
        assert (local.day, local.time(), local.month % 3) == (1, dt.time(0, 0), 1)
        assert text == f"{local:%b} {local.year}"
    # Ticks seconds apart read seconds, with the zone on each side of the change.
    assert all(berlin(t).second % 10 == 0 for t in seconds["tickvals"])
    assert f"{berlin(seconds['tickvals'][0]):%H:%M:%S} CEST" in seconds["ticktext"][0]
    assert seconds["ticktext"][-1].startswith(f"{berlin(seconds['tickvals'][-1]):%H:%M:%S} CET")
