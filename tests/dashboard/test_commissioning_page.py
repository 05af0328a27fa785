"""The drive page commissions a motor in Chromium: upload tests, see the fits, apply.

A real `dcmonitor serve`; the recordings are simulated standstill steps and a
no-load run of a plant of the family whose parameters differ from the drive's.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Iterator
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest
from browser_fleet import signed_in
from playwright.sync_api import Browser, Page, expect

from dcmonitor.physics.commissioning.commission import Recording
from dcmonitor.recording_csv import write_recording_csv
from dcmonitor.simulation import commissioning_tests as ct
from dcmonitor.simulation import family
from serving import ServeProcess

TIMEOUT_MS = 30_000
SEED = 0


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServeProcess]:
    s = ServeProcess(tmp_path_factory.mktemp("comm") / "comm.db").start()
    try:
        assert s.http.post("/api/v1/drives", json={"id": "mill"}).status_code == 201
        yield s
    finally:
        s.close()


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("rec")
    plant = family.plant(SEED)
    still, nl = ct.standstill(plant, SEED), ct.no_load(plant, SEED)
    paths = {
        "standstill": out / "still.csv",
        "no-load": out / "run.csv",
        "blind": out / "blind.csv",
    }
    write_recording_csv(
        paths["standstill"], Recording("s", still.sim.t, still.sim.va, still.sim.ia)
    )
    write_recording_csv(
        paths["no-load"], Recording("n", nl.sim.t, nl.sim.va, nl.sim.ia, nl.speed_rad_s)
    )
    write_recording_csv(paths["blind"], Recording("n", nl.sim.t, nl.sim.va, nl.sim.ia))
    return paths


def _stream_no_load(server: ServeProcess, drive_id: str) -> tuple[ct.Recording, float]:
    """A no-load run of the plant streamed into ``drive_id``, ending 60 s ago."""
    nl = ct.no_load(family.plant(SEED), SEED)
    t0 = time.time() - 260.0
    for k, lo in enumerate(range(0, nl.sim.t.size, 10_000)):
        part = slice(lo, lo + 10_000)
        batch = {
            "seq": k,
            "t0": t0 + float(nl.sim.t[lo]),
            "dt": 0.001,
            "va": nl.sim.va[part].tolist(),
            "ia": nl.sim.ia[part].tolist(),
        }
        r = server.http.post(f"/api/v1/drives/{drive_id}/samples", json=batch)
        assert r.status_code == 200, r.text
    return nl, t0


def _page(browser: Browser, token: str) -> tuple[Page, list[str]]:
    page = signed_in(browser, token)
    return page, page.errors  # type: ignore[attr-defined]


def test_upload_fit_plot_and_apply(
    browser: Browser, server: ServeProcess, recordings: dict[str, Path], tmp_path: Path
) -> None:
    page, errors = _page(browser, server.admin_token)
    page.goto(server.url + "/#/drive/mill")
    page.locator("#file-standstill").set_input_files(str(recordings["standstill"]))
    page.locator("#file-no-load").set_input_files(str(recordings["no-load"]))
    page.locator("#commissioning-fit").click()
    expect(page.locator("#commissioning-message")).to_have_text(
        "proposal from standstill, no-load", timeout=TIMEOUT_MS
    )
    # Each fit is drawn: measured and fitted traces in a plotly chart.
    expect(page.locator("#commissioning-fits .fit")).to_have_count(2)
    expect(page.locator("#fit-0-0 .scatterlayer .trace")).to_have_count(2, timeout=TIMEOUT_MS)
    expect(page.locator("#fit-1-0 .scatterlayer .trace")).to_have_count(2)
    plant = family.plant(SEED)
    row = page.locator("#commissioning-proposal tr[data-param='Ra0']")
    cells = row.locator("td")
    expect(cells.nth(1)).to_have_text("3.43")
    proposed = float(cells.nth(2).inner_text())
    assert proposed == pytest.approx(plant.motor.Ra0, rel=0.005)
    expect(cells.nth(4)).to_have_text("standstill test still.csv")
    expect(page.locator("#commissioning-proposal tr[data-param='k0'] td").nth(4)).to_have_text(
        "unchanged"
    )
    assert server.http.get("/api/v1/drives/mill").json()["motor"]["Ra0"] == 3.43
    page.locator("#commissioning").screenshot(path=str(tmp_path / "commissioning.png"))
    # Apply on confirmation: the drive is reconfigured, the configuration shows it.
    page.once("dialog", lambda d: d.accept())
    page.locator("#commissioning-apply").click()
    expect(page.locator("#commissioning-message")).to_have_text(
        re.compile(r"^applied: the drive runs with the commissioned motor \(\d+ parameters"),
        timeout=TIMEOUT_MS,
    )
    motor = server.http.get("/api/v1/drives/mill").json()["motor"]
    assert motor["Ra0"] == pytest.approx(proposed, rel=1e-4)
    expect(page.locator("input[name='motor.Ra0']")).to_have_value(
        re.compile(rf"^{str(motor['Ra0'])[:6]}"), timeout=TIMEOUT_MS
    )
    assert errors == []


def test_a_refused_test_says_what_it_lacks_and_a_viewer_sees_no_commissioning(
    browser: Browser, server: ServeProcess, recordings: dict[str, Path]
) -> None:
    page, errors = _page(browser, server.admin_token)
    page.goto(server.url + "/#/drive/mill")
    page.locator("#file-no-load").set_input_files(str(recordings["blind"]))
    page.locator("#commissioning-fit").click()
    expect(page.locator("#commissioning-message")).to_have_text(
        re.compile(r"^refused: tests\.0: no-load: ke: needs a measured speed"), timeout=TIMEOUT_MS
    )
    expect(page.locator("#commissioning-apply")).to_be_disabled()
    viewer, _ = _page(browser, server.token("viewer"))
    viewer.goto(server.url + "/#/drive/mill")
    expect(viewer.get_by_text("read only: an admin token can edit it")).to_be_visible(
        timeout=TIMEOUT_MS
    )
    expect(viewer.locator("#commissioning")).to_have_count(0)
    assert [e for e in errors if "422" not in e] == []


def test_a_span_of_the_drives_own_samples(browser: Browser, server: ServeProcess) -> None:
    plant = family.plant(SEED)
    assert server.http.post("/api/v1/drives", json={"id": "line2"}).status_code == 201
    motor = server.http.get("/api/v1/drives/line2").json()["motor"] | {
        "Ra0": plant.motor.Ra0,
        "La": plant.motor.La,
    }
    assert server.http.patch("/api/v1/drives/line2", json={"motor": motor}).status_code == 200
    nl, t0 = _stream_no_load(server, "line2")
    page, errors = _page(browser, server.admin_token)
    page.goto(server.url + "/#/drive/line2")
    expect(page.locator("#span-held")).to_have_text(
        re.compile("^raw samples held from "), timeout=TIMEOUT_MS
    )
    page.locator("#span-kind").select_option("no-load")
    k = int(np.flatnonzero(np.isfinite(nl.speed_rad_s))[0])
    at = t0 + float(nl.sim.t[k])
    page.locator("#span-speed").fill(f"{nl.speed_rad_s[k]:.4f}")
    local = datetime.fromtimestamp(math.floor(at)).strftime("%Y-%m-%dT%H:%M:%S")
    page.locator("#span-speed-at").fill(local)
    page.locator("#span-add").click()
    expect(page.locator("#span-list li[data-kind='no-load']")).to_have_count(1)
    page.locator("#commissioning-fit").click()
    expect(page.locator("#commissioning-message")).to_have_text(
        "proposal from no-load", timeout=TIMEOUT_MS
    )
    cells = page.locator("#commissioning-proposal tr[data-param='ke'] td")
    assert float(cells.nth(2).inner_text()) == pytest.approx(plant.motor.ke, rel=0.01)
    expect(cells.nth(4)).to_have_text(re.compile(r"^no-load test span "))
    assert errors == []


def test_the_drive_page_shows_the_refinement_and_switches_it_on(
    browser: Browser, server: ServeProcess
) -> None:
    assert server.http.post("/api/v1/drives", json={"id": "line3"}).status_code == 201
    _stream_no_load(server, "line3")
    page, errors = _page(browser, server.admin_token)
    page.goto(server.url + "/#/drive/line3")
    expect(page.locator("#refinement-table tr[data-param='k0'] td").nth(1)).to_have_text(
        "4.33", timeout=TIMEOUT_MS
    )
    expect(page.locator("#refinement-state")).to_have_text(
        re.compile(r"blocks of 60 s of observed running; shown only \(refine_thermal is off")
    )
    page.get_by_role("button", name="Edit").click()
    page.locator("input[name='refine_thermal']").check()
    page.get_by_role("button", name="Save").click()
    expect(page.locator("input[name='refine_thermal']")).to_be_checked(timeout=TIMEOUT_MS)
    assert server.http.get("/api/v1/drives/line3").json()["refine_thermal"] is True
    assert errors == []
