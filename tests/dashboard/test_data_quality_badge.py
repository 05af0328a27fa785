"""Implausible data on the dashboard, in real headless Chromium: a drive whose current
channel freezes gets a badge on the fleet page and on its own page, its temperature is
drawn as a held prediction, and the badge clears live when the samples are plausible again.

Two smooth-ripple drives stream in real time (0.5 s batches stamped with the wall clock)
to a real `dcmonitor serve`; the test freezes one drive's current channel at will."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from browser_fleet import screenshot
from playwright.sync_api import Page, expect

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.ripple_plant import synthetic_run
from serving import ServeProcess

TIMEOUT_MS = 30_000
BATCH = 500  # samples of 1 ms: a batch every 0.5 s


@dataclass
class Feed:
    """What the dashboard tests of this module need of a fleet: a server and its url."""

    server: ServeProcess
    stop: threading.Event = field(default_factory=threading.Event)
    frozen: threading.Event = field(default_factory=threading.Event)
    caught_up: threading.Event = field(default_factory=threading.Event)  # backlog posted

    @property
    def url(self) -> str:
        return self.server.url


def _stream(feed: Feed, drive: str, seed: int, faulty: bool) -> None:
    run = synthetic_run(MotorParameters(), 600.0, noise_seed=seed)
    http = feed.server.http
    start = time.time() - 30.0  # 30 s of history at once, then in real time
    k = seq = 0
    last = 0.0
    while not feed.stop.is_set() and k + BATCH <= run.t.size:
        t0 = start + float(run.t[k])
        t_end = start + float(run.t[k + BATCH - 1])
        if t_end > time.time():  # sent once its last sample is taken, as a gateway does
            feed.caught_up.set()
            time.sleep(min(0.1, t_end - time.time()))
            continue
        ia = run.ia[k : k + BATCH].copy()
        if faulty and feed.frozen.is_set():
            ia[:] = last  # the channel repeats its last reading bit for bit
        last = float(ia[-1])
        r = http.post(f"/api/v1/drives/{drive}/samples",
                      json={"seq": seq, "t0": t0, "dt": 1e-3, "va": run.va[k : k + BATCH].tolist(),
                            "ia": ia.tolist()})  # fmt: skip
        assert r.status_code == 200, r.text
        k += BATCH
        seq += 1


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Feed]:
    """Named `fleet` so that the shared `page` fixture signs the browser in as its admin."""
    server = ServeProcess(Path(tmp_path_factory.mktemp("dq")) / "dq.db").start()
    feed = Feed(server)
    for d in ("good-1", "bad-1"):
        assert server.http.post("/api/v1/drives", json={"id": d, "name": d}).status_code == 201
    threads = [threading.Thread(target=_stream, args=(feed, d, s, d == "bad-1"), daemon=True)
               for s, d in enumerate(("good-1", "bad-1"), start=1)]  # fmt: skip
    for th in threads:
        th.start()
    try:
        yield feed
    finally:
        feed.stop.set()
        for th in threads:
            th.join(timeout=10)
        server.close()


def test_a_frozen_channel_is_badged_on_both_pages_and_clears_live(page: Page, fleet: Feed) -> None:
    page.goto(fleet.url + "/")
    bad = page.locator('#fleet tbody tr[data-drive-id="bad-1"]')
    good = page.locator('#fleet tbody tr[data-drive-id="good-1"]')
    expect(bad).to_have_attribute("data-quality", "ok", timeout=TIMEOUT_MS)
    expect(bad.locator(".badge.dq")).to_be_hidden()
    assert fleet.caught_up.wait(30)  # running steadily, in real time
    fleet.frozen.set()
    expect(bad).to_have_attribute("data-quality", "implausible", timeout=TIMEOUT_MS)
    badge = bad.locator(".badge.dq-implausible")
    expect(badge).to_be_visible()
    expect(badge).to_have_text("implausible data: current frozen")
    expect(bad.locator(".obs")).to_have_text("prediction (implausible data)")
    assert good.get_attribute("data-quality") == "ok"
    expect(good.locator(".badge.dq")).to_be_hidden()
    screenshot(page, "fleet-implausible")

    page.goto(fleet.url + "/#/drive/bad-1")
    head = page.locator("#drive-data-quality")
    expect(head).to_have_attribute("data-state", "implausible", timeout=TIMEOUT_MS)
    expect(head).to_contain_text("implausible data: current frozen · held since")
    expect(page.locator(".card.model-only .label", has_text="armature temperature")).to_be_visible()
    expect(page.locator(".cards")).to_contain_text("held as a prediction (implausible data)")
    held = ("(() => { const d = document.getElementById('chart-temperature').data;"
            " const t = d.find(x => x.name === 'prediction, implausible data (°C)');"
            " return t ? t.y.filter(v => v !== null).length : -1; })()")  # fmt: skip
    page.wait_for_function(f"{held} >= 2", timeout=TIMEOUT_MS)
    screenshot(page, "drive-implausible")

    fleet.frozen.clear()  # the channel works again: plausible, live, without a reload
    expect(head).to_have_attribute("data-state", "ok", timeout=TIMEOUT_MS)
    expect(head).to_have_text("data plausible")
    events = fleet.server.http.get("/api/v1/drives/bad-1/events").json()
    assert [e["kind"] for e in events] == ["data_implausible", "data_plausible"]
    assert events[0]["reason"] == "current frozen"
