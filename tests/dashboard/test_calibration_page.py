"""The drive page shows the automatic cold calibration and lets an admin declare the motor cold.

A real `dcmonitor serve` gets 400 s of a cold motor whose Ra0 is 6 % above the
nameplate (stamped relative to now); Debian's Chromium shows the result.
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from browser_fleet import signed_in
from playwright.sync_api import Browser, Page, expect

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.plant import Converter, PlantParameters
from dcmonitor.simulation.scenarios import PAPER_LOAD_NM_S
from dcmonitor.simulation.schedule import Segment
from dcmonitor.simulation.simulator import simulate
from serving import ServeProcess

TIMEOUT_MS = 30_000


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServeProcess]:
    s = ServeProcess(tmp_path_factory.mktemp("cal") / "cal.db").start()
    try:
        assert (
            s.http.post("/api/v1/drives", json={"id": "kiln", "name": "kiln fan"}).status_code
            == 201
        )
        plant = PlantParameters(motor=MotorParameters(Ra0=3.43 * 1.06),
                                converter=Converter(choke_h=0.15))  # fmt: skip
        segs = [Segment(0.0, speed_ref_rad_s=86.0, load_nm_s_per_rad=PAPER_LOAD_NM_S)]
        sim = simulate(plant, segs, 400.0)
        t0 = time.time() - 460.0
        for k, lo in enumerate(range(0, sim.t.size, 10_000)):
            part = slice(lo, lo + 10_000)
            r = s.http.post("/api/v1/drives/kiln/samples", json={
                "seq": k, "t0": t0 + float(sim.t[lo]), "dt": 0.001,
                "va": sim.va[part].tolist(), "ia": sim.ia[part].tolist()})  # fmt: skip
            assert r.status_code == 200, r.text
        yield s
    finally:
        s.close()


@pytest.fixture
def admin_page(browser: Browser, server: ServeProcess) -> Iterator[Page]:
    page = signed_in(browser, server.admin_token)
    try:
        yield page
    finally:
        page.context.close()
    assert page.errors == []  # type: ignore[attr-defined]


def test_the_drive_page_lists_the_calibration_and_arms_the_next(
    admin_page: Page, server: ServeProcess, tmp_path: Path
) -> None:
    page = admin_page
    page.goto(server.url + "/#/drive/kiln")
    row = page.locator("#calibration-list tbody tr[data-kind='calibration']")
    expect(row).to_have_count(1, timeout=TIMEOUT_MS)
    cells = row.locator("td")
    expect(cells.nth(1)).to_have_text("new drive")
    expect(cells.nth(2)).to_have_text(re.compile(r"^×1\.0[56]\d\d$"))
    expect(cells.nth(3)).to_have_text(re.compile(r"^3\.4300 → 3\.6\d\d\d Ω$"))
    expect(cells.nth(4)).to_have_text("applied")
    page.locator("#declare-cold").click()
    expect(page.locator("#calibration-message")).to_have_text(
        "armed: the next 300 s of running calibrate Ra0", timeout=TIMEOUT_MS
    )
    page.screenshot(path=str(tmp_path / "calibration.png"))
