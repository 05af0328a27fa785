"""``GET …/forecast``: the drive's recent duty repeated from its present estimate, through
the API on a real SQLite file."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fastapi.testclient import TestClient

from dcmonitor.physics.duty import DutyProfile, forecast
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.physics.thermal import steady_state_rise_k
from dcmonitor.simulation.ripple_plant import synthetic_run
from serving import authorized

RUN = synthetic_run(MotorParameters(), 130.0, noise_seed=2)


def test_the_forecast_repeats_the_recent_duty_from_the_present_estimate(client: TestClient) -> None:
    limits = {"warning_rise_k": 2.0, "trip_rise_k": 4.0}  # low: the drive reaches them
    assert client.post("/api/v1/drives", json={"id": "m1", "limits": limits}).status_code == 201
    for seq in range(130):
        assert client.post("/api/v1/drives/m1/samples", json=RUN.batch(seq)).status_code == 200
    est = client.get("/api/v1/drives/m1/estimate").json()
    r = client.get("/api/v1/drives/m1/forecast", params={"window_s": 60})
    assert r.status_code == 200, r.text
    f = r.json()
    assert f["t"] == est["t"] and f["temperature_c"] == est["temperature_c"]
    hist = client.get(
        "/api/v1/drives/m1/history",
        params={"start": est["t"] - 60, "end": est["t"], "max_points": 10_000},
    ).json()
    assert f["rows"] == len(hist["t"]) >= 59
    # The same forecast from the rows the history serves, with the drive's motor.
    rows_t = np.array(hist["t"])
    i = np.array(hist["current_rms_a_mean"])
    w = np.array(hist["speed_rad_s_mean"])
    mine = forecast(MotorParameters(), DutyProfile.from_samples(rows_t, i, w),
                    est["temperature_rise_k"], 2.0, 4.0)  # fmt: skip
    assert f["cycle_peak_rise_k"] == pytest.approx(mine.cycle_peak_rise_k, rel=1e-9)
    assert f["time_to_trip_s"] == pytest.approx(mine.time_to_trip_s, rel=1e-9)
    # A steady drive: the cycle settles where its mean heating does.
    i_rms = float(np.sqrt(np.mean(i**2)))
    steady = steady_state_rise_k(MotorParameters(), i_rms, float(w.mean()))
    assert f["cycle_peak_rise_k"] == pytest.approx(steady, rel=0.02)
    # The projection starts at the present temperature and crosses trip when it says.
    traj = f["trajectory"]
    assert traj["t"][0] == est["t"] and traj["temperature_c"][0] == pytest.approx(
        est["temperature_c"]
    )
    trip_c = f["temperature_c"] - f["rise_k"] + 4.0
    assert math.isfinite(f["time_to_trip_s"]) and f["time_to_trip_s"] > 0
    crossing = est["t"] + f["time_to_trip_s"]
    pairs = list(zip(traj["t"], traj["temperature_c"], strict=True))
    assert all(c < trip_c + 1e-9 for t, c in pairs if t < crossing)  # below trip until then
    assert any(c >= trip_c for t, c in pairs if t >= crossing)  # and at or above it after
    assert f["duty_scale_limit"] < 1.0 and f["duty_margin_pct"] < 0  # it must shrink


def test_forecast_refusals_name_what_is_wrong(client: TestClient) -> None:
    assert client.post("/api/v1/drives", json={"id": "m2"}).status_code == 201
    r = client.get("/api/v1/drives/m2/forecast")
    assert r.status_code == 404 and "no samples" in r.text
    assert client.post("/api/v1/drives/m2/samples", json=RUN.batch(0)).status_code == 200
    r = client.get("/api/v1/drives/m2/forecast")
    assert r.status_code == 404 and "fewer than 2 history rows" in r.text
    for bad in ({"window_s": 59}, {"window_s": 3601}, {"window_s": "ten"}, {"windows": 600}):
        r = client.get("/api/v1/drives/m2/forecast", params=bad)
        assert r.status_code == 422 and next(iter(bad)) in r.text, (bad, r.text)
    assert client.get("/api/v1/drives/nope/forecast").status_code == 404


def test_the_fleets_forecasts_are_the_drives_own_summarised(client: TestClient) -> None:
    for d in ("f1", "f2", "f3"):
        assert client.post("/api/v1/drives", json={"id": d}).status_code == 201
    for seq in range(30):
        for d in ("f1", "f2"):  # f3 has no samples: no forecast
            assert (
                client.post(f"/api/v1/drives/{d}/samples", json=RUN.batch(seq)).status_code == 200
            )
    r = client.get("/api/v1/forecasts", params={"window_s": 120})
    assert r.status_code == 200, r.text
    got = {f["drive_id"]: f for f in r.json()}
    assert set(got) == {"f1", "f2"}
    own = client.get("/api/v1/drives/f1/forecast", params={"window_s": 120}).json()
    for key in ("t", "time_to_trip_s", "time_to_warning_s", "cycle_peak_c", "duty_scale_limit"):
        assert got["f1"][key] == own[key], key
    assert client.get("/api/v1/forecasts", params={"window_s": 30}).status_code == 422
    gateway = authorized(client, "gateway", "f2")
    assert [f["drive_id"] for f in gateway.get("/api/v1/forecasts").json()] == ["f2"]
