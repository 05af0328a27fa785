"""A browser on one API node follows a drive whose batches go in through another node
and are applied by a worker: the estimates reach every node over the live subjects."""

from __future__ import annotations

import threading
import time

from playwright.sync_api import Browser

from cluster import Cluster
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.ripple_plant import synthetic_run

TIMEOUT_MS = 30_000


def test_node_a_shows_live_what_node_b_ingested(cluster: Cluster, browser: Browser) -> None:
    a, b = cluster.node(), cluster.node()
    cluster.worker()
    r = b.http.post("/api/v1/drives", json={"id": "x1", "name": "extruder x1",
                                            "cold_at_creation": False})  # fmt: skip
    assert r.status_code == 201
    cluster.wait_for("node A to learn of the drive",
                     lambda: a.http.get("/api/v1/drives/x1").status_code == 200)  # fmt: skip
    run = synthetic_run(MotorParameters(), 40.0, noise_seed=5)
    stop = threading.Event()
    t0 = time.time() - 40.0  # stamped in the last minute: live, not history

    def stream() -> None:
        for seq in range(40):
            if stop.is_set():
                return
            assert b.http.post("/api/v1/drives/x1/samples",
                               json=run.batch(seq, t0_s=t0)).status_code == 200  # fmt: skip
            time.sleep(0.25)

    sender = threading.Thread(target=stream)
    sender.start()
    context = browser.new_context(viewport={"width": 1400, "height": 900})
    context.add_init_script(f"sessionStorage.setItem('dcmonitor.token', {a.admin_token!r})")
    page = context.new_page()
    try:
        page.goto(a.url + "/#/drive/x1")
        # The chart exists once the page has its drive (0 points until then).
        count = ("((c) => c && c.data && c.data.length ? c.data[0].x.length : 0)"
                 "(document.getElementById('chart-temperature'))")  # fmt: skip
        page.wait_for_function(f"{count} > 0", timeout=TIMEOUT_MS)
        before = page.evaluate(count)
        page.wait_for_function(f"{count} > {before}", timeout=TIMEOUT_MS)  # live, not once
        est = a.http.get("/api/v1/drives/x1/estimate")
        assert est.status_code == 200 and est.json()["speed_rad_s"] > 10.0
    finally:
        stop.set()
        sender.join(timeout=30)
        context.close()
