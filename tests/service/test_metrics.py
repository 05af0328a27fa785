"""/metrics, scraped and parsed with the Prometheus client's own parser."""

from __future__ import annotations

import json
from typing import Any

import pytest
from fastapi.testclient import TestClient
from prometheus_client.parser import text_string_to_metric_families

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.ripple_plant import SyntheticRun, synthetic_run
from serving import make_token


@pytest.fixture(scope="module")
def run() -> SyntheticRun:
    return synthetic_run(MotorParameters(), 4.0, noise_seed=21)


def _scrape(client: TestClient) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    r = client.get("/metrics")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
    out = {}
    for family in text_string_to_metric_families(r.text):
        for s in family.samples:
            out[(s.name, tuple(sorted(s.labels.items())))] = s.value
    return out


def test_metrics_count_ingest_and_report_each_drive(client: TestClient, run: SyntheticRun) -> None:
    client.post("/api/v1/drives", json={"id": "m1"})
    client.post("/api/v1/drives", json={"id": "idle"})
    for seq in range(3):
        assert client.post("/api/v1/drives/m1/samples", json=run.batch(seq)).status_code == 200
    assert client.post("/api/v1/drives/m1/samples", json=run.batch(2)).json()["duplicate"]
    bad = (
        json.dumps(run.batch(3)).replace('"va": [', '"va": [NaN, ').replace('"ia": [', '"ia": [0, ')
    )
    client.post("/api/v1/drives/m1/samples", content=bad,
                headers={"content-type": "application/json"})  # fmt: skip
    assert client.post("/api/v1/drives/m1/samples",
                       json=run.batch(1) | {"seq": 9}).status_code == 409  # fmt: skip
    m = _scrape(client)
    assert m[("dcmonitor_samples_ingested_total", ())] == 3000
    assert m[("dcmonitor_batches_ingested_total", (("transport", "http"),))] == 3
    assert m[("dcmonitor_batches_duplicate_total", ())] == 1
    assert m[("dcmonitor_batches_rejected_total", (("reason", "invalid"),))] == 1
    assert m[("dcmonitor_batches_rejected_total", (("reason", "time_went_back"),))] == 1
    assert m[("dcmonitor_batches_rejected_total", (("reason", "forbidden"),))] == 0
    assert m[("dcmonitor_ingest_latency_seconds_count", ())] == 4  # 3 applied, 1 retry
    est: dict[str, Any] = client.get("/api/v1/drives/m1/estimate").json()
    drive = (("drive", "m1"),)
    assert m[("dcmonitor_armature_temperature_celsius", drive)] == pytest.approx(
        est["temperature_c"]
    )
    assert m[("dcmonitor_speed_rad_per_second", drive)] == pytest.approx(est["speed_rad_s"])
    assert m[("dcmonitor_estimate_age_seconds", drive)] > 0  # the run's times are of 2023
    assert m[("dcmonitor_active_alarms", (("drive", "idle"),))] == 0
    assert m[("dcmonitor_numeric_resets_total", drive)] == 0
    assert m[("dcmonitor_numeric_resets_total", (("drive", "idle"),))] == 0
    assert ("dcmonitor_armature_temperature_celsius", (("drive", "idle"),)) not in m  # no data


def test_metrics_need_a_viewer_or_admin_token(client: TestClient) -> None:
    client.post("/api/v1/drives", json={"id": "m1"})
    gateway = {"authorization": f"Bearer {make_token(client, 'gateway', 'm1')}"}
    assert client.get("/metrics", headers=gateway).status_code == 403
    assert client.get("/metrics", headers={"authorization": ""}).status_code == 401
    viewer = {"authorization": f"Bearer {make_token(client, 'viewer')}"}
    assert client.get("/metrics", headers=viewer).status_code == 200
    assert client.get("/healthz", headers={"authorization": ""}).text == "ok"


def test_numeric_resets_are_counted_per_drive_this_process_owns() -> None:
    from dcmonitor.service.metrics import Metrics

    text = Metrics(lambda: [("mine", None, 0, 7), ("elsewhere", None, 0, None)]).exposition()
    families = text_string_to_metric_families(text.decode())
    samples = {(s.name, tuple(s.labels.items())): s.value for f in families for s in f.samples}
    assert samples[("dcmonitor_numeric_resets_total", (("drive", "mine"),))] == 7
    assert ("dcmonitor_numeric_resets_total", (("drive", "elsewhere"),)) not in samples
