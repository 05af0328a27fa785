"""The drive page shows where the cold calibration stands and lets an admin declare the motor
cold.

A real `dcmonitor serve` gets 400 s of a cold motor whose Ra0 is 6 % above the
nameplate (stamped relative to now) on two drives: one created with the admin's word that
the motor is cold, calibrated from its first run, and one created with the defaults, not
calibrated, for nothing says its motor was not warm. Debian's Chromium shows the result.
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
        kiln = {"id": "kiln", "name": "kiln fan", "cold_at_creation": True}
        assert s.http.post("/api/v1/drives", json=kiln).status_code == 201
        assert s.http.post("/api/v1/drives", json={"id": "mill"}).status_code == 201
        plant = PlantParameters(motor=MotorParameters(Ra0=3.43 * 1.06),
                                converter=Converter(choke_h=0.15))  # fmt: skip
        segs = [Segment(0.0, speed_ref_rad_s=86.0, load_nm_s_per_rad=PAPER_LOAD_NM_S)]
        sim = simulate(plant, segs, 400.0)
        t0 = time.time() - 460.0
        for drive in ("kiln", "mill"):
            for k, lo in enumerate(range(0, sim.t.size, 10_000)):
                part = slice(lo, lo + 10_000)
                r = s.http.post(f"/api/v1/drives/{drive}/samples", json={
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
    state = page.locator("#calibration-state")
    expect(state).to_have_attribute("data-state", "calibrated", timeout=TIMEOUT_MS)
    expect(state).to_have_text(re.compile(r"^calibrated \(new drive\): Ra0 x 1\.0[56]"))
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
    expect(state).to_have_attribute("data-state", "armed", timeout=TIMEOUT_MS)
    expect(state).to_have_text(re.compile(
        r"^declared cold: the next 300 s of running calibrate Ra0; in use: calibrated \(new "
        r"drive\): Ra0 x 1\.0[56]"))  # fmt: skip
    page.screenshot(path=str(tmp_path / "calibration.png"))


def test_a_drive_without_evidence_of_a_cold_motor_says_it_is_not_calibrated(
    admin_page: Page, server: ServeProcess
) -> None:
    page = admin_page
    page.goto(server.url + "/#/drive/mill")
    state = page.locator("#calibration-state")
    expect(state).to_have_attribute("data-state", "not_calibrated", timeout=TIMEOUT_MS)
    expect(state).to_have_text(re.compile(
        r"^not calibrated — motor may have been warm: no admin's word that it was at ambient "
        r"and no standstill of 5\.8 h seen"))  # fmt: skip
    expect(page.locator("#calibration-list tbody td.empty")).to_have_text("no calibration yet")
