"""The HTTP API against a real SQLite file: drives, ingest, estimates, history, restart."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fastapi.testclient import TestClient

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.ripple_plant import RECENT_EPOCH_S, SyntheticRun, synthetic_run
from serving import api_client, authorized

T0 = RECENT_EPOCH_S


@pytest.fixture(scope="module")
def run() -> SyntheticRun:
    return synthetic_run(MotorParameters(), 30.0, noise_seed=4)


def _create(client: TestClient, drive_id: str = "m1") -> None:
    r = client.post("/api/v1/drives", json={"id": drive_id, "name": "mill 1"})
    assert r.status_code == 201, r.text


def test_create_list_get_delete(client: TestClient) -> None:
    _create(client)
    assert [d["id"] for d in client.get("/api/v1/drives").json()] == ["m1"]
    d = client.get("/api/v1/drives/m1").json()
    assert d["name"] == "mill 1"
    assert d["motor"]["Ra0"] == 3.43
    assert d["estimator"]["states"] == 5
    assert client.delete("/api/v1/drives/m1").status_code == 204
    r = client.get("/api/v1/drives/m1")
    assert r.status_code == 404
    assert r.json() == {"detail": "drive 'm1' not found"}


def test_duplicate_drive_is_a_conflict(client: TestClient) -> None:
    _create(client)
    r = client.post("/api/v1/drives", json={"id": "m1"})
    assert r.status_code == 409
    assert r.json() == {"detail": "drive 'm1' already exists"}


def test_invalid_motor_names_the_field(client: TestClient) -> None:
    r = client.post("/api/v1/drives", json={"id": "m1", "motor": {"Ra0": -1}})
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"] == ["body", "motor", "Ra0"]
    assert client.get("/api/v1/drives").json() == []


def test_patch_keeps_the_thermal_memory(client: TestClient, run: SyntheticRun) -> None:
    _create(client)
    for seq in range(3):
        client.post("/api/v1/drives/m1/samples", json=run.batch(seq))
    before = client.get("/api/v1/drives/m1/estimate").json()
    r = client.patch("/api/v1/drives/m1", json={"name": "mill one", "ambient_c": 20.0})
    assert r.status_code == 200
    assert r.json()["name"] == "mill one"
    after = client.get("/api/v1/drives/m1/estimate").json()
    assert after["temperature_rise_k"] == before["temperature_rise_k"]


def test_ingest_converges_on_the_speed(client: TestClient, run: SyntheticRun) -> None:
    _create(client)
    for seq in range(30):
        r = client.post("/api/v1/drives/m1/samples", json=run.batch(seq))
        assert r.status_code == 200, r.text
        assert r.json()["accepted"] is True
    est = client.get("/api/v1/drives/m1/estimate").json()
    assert est["t"] == pytest.approx(T0 + 30.0)
    assert est["speed_rad_s"] == pytest.approx(run.truth[-1, 1], rel=0.01)
    assert est["speed_rpm"] == pytest.approx(est["speed_rad_s"] * 60 / (2 * np.pi))
    assert est["temperature_c"] == pytest.approx(20.0 + est["temperature_rise_k"])
    assert est["limits"]["continuous_current_a"] > 9.0
    assert est["alarm"] == "ok"


def test_estimate_carries_the_temperature_standard_deviation(
    client: TestClient, run: SyntheticRun
) -> None:
    """The filter's temperature variance with the Ra0 uncertainty: the same as an estimator
    fed the same samples gives, and it shrinks from its initial value while current flows."""
    from dcmonitor.estimation.estimator import DriveEstimator

    _create(client)
    initial_sd = np.sqrt(client.get("/api/v1/drives/m1").json()["estimator"]["p0_temperature_k2"])
    reference = DriveEstimator()
    sds = []
    for seq in range(30):
        batch = run.batch(seq)
        est = client.post("/api/v1/drives/m1/samples", json=batch).json()["estimate"]
        t = batch["t0"] + batch["dt"] * np.arange(len(batch["va"]))
        rows = reference.process(t, batch["va"], batch["ia"])
        assert est["temperature_sd_k"] == pytest.approx(rows.temperature_sd_k[-1], rel=1e-12)
        sds.append(est["temperature_sd_k"])
    est = client.get("/api/v1/drives/m1/estimate").json()
    estimator = client.app.state.fleet.runtime("m1").estimator  # type: ignore[attr-defined]
    assert est["temperature_sd_k"] == estimator.temperature_sd_k
    assert est["temperature_sd_k"] == sds[-1]
    # 7-8 A through the winding for 30 s: the resistance, hence the temperature, is observed:
    # the filter's own sd shrinks well below its initial 10 K; Ra0 known to 5 % keeps 12.5 K.
    filter_sd = np.sqrt(estimator.covariance[2, 2])
    assert initial_sd == 10.0 and filter_sd < 0.5 * initial_sd
    ra0_sd = (1.0 + 0.004 * estimator.state[2]) * 0.05 / 0.004
    assert est["temperature_sd_k"] == pytest.approx(np.hypot(filter_sd, ra0_sd), rel=1e-12)
    assert est["temperature_sd_k"] < sds[4] < sds[0]


def test_temperature_standard_deviation_is_documented_with_its_unit(client: TestClient) -> None:
    schema = client.get("/openapi.json").json()["components"]["schemas"]["Estimate"]
    assert "temperature_sd_k" in schema["required"]
    assert schema["properties"]["temperature_sd_k"]["description"] == (
        "standard deviation of the armature temperature estimate, K: the filter's covariance "
        "combined with the uncertainty of the configured cold resistance Ra0 "
        "— the same for the rise and the absolute temperature"
    )
    history = client.get("/openapi.json").json()["paths"]["/api/v1/drives/{drive_id}/history"]
    assert "temperature_sd_k" in history["get"]["description"]
    assert "square root of their mean variance" in history["get"]["description"]


def test_history_rows_and_buckets_carry_the_temperature_standard_deviation(
    client: TestClient, run: SyntheticRun
) -> None:
    """Each row its own; a bucket the RMS of its rows' (from the rows and from the rollup)."""
    _create(client)
    for seq in range(30):
        client.post("/api/v1/drives/m1/samples", json=run.batch(seq))
    url = "/api/v1/drives/m1/history"
    rows = client.get(url, params={"start": T0, "end": T0 + 30.0, "max_points": 1000}).json()
    assert rows["n"] == [1] * 30
    sd = np.array(rows["temperature_sd_k"])
    assert np.all(sd > 0.0) and sd[-1] < sd[0]
    est = client.get("/api/v1/drives/m1/estimate").json()
    assert rows["t"][-1] == est["t"]
    assert sd[-1] == pytest.approx(est["temperature_sd_k"], rel=1e-12)
    five = client.get(url, params={"start": T0, "end": T0 + 30.0, "max_points": 5}).json()
    first = sd[: five["n"][0]]
    assert five["temperature_sd_k"][0] == pytest.approx(np.sqrt(np.mean(first**2)), rel=1e-12)
    rollup = client.get(url, params={"start": T0, "end": T0 + 100.0, "max_points": 1}).json()
    assert rollup["n"] == [30]  # a 100 s bucket: read from the 10 s rollup
    assert rollup["temperature_sd_k"] == [pytest.approx(np.sqrt(np.mean(sd**2)), rel=1e-12)]
    csv = client.get(url, params={"start": T0, "end": T0 + 30.0, "max_points": 5,
                                  "format": "csv"}).text.splitlines()  # fmt: skip
    col = csv[0].split(",").index("temperature_sd_k")
    assert float(csv[1].split(",")[col]) == pytest.approx(five["temperature_sd_k"][0])


def test_duplicate_seq_is_not_applied_twice(client: TestClient, run: SyntheticRun) -> None:
    _create(client)
    first = client.post("/api/v1/drives/m1/samples", json=run.batch(0)).json()
    second = client.post("/api/v1/drives/m1/samples", json=run.batch(1)).json()
    again = client.post("/api/v1/drives/m1/samples", json=run.batch(1)).json()
    assert (first["accepted"], second["accepted"], again["accepted"]) == (True, True, False)
    assert again["duplicate"] is True
    assert again["estimate"] == second["estimate"]
    hist = client.get("/api/v1/drives/m1/history", params={"start": T0, "end": T0 + 10}).json()
    assert sum(hist["n"]) == 2  # one row per second, not three


def test_batch_back_in_time_is_refused(client: TestClient, run: SyntheticRun) -> None:
    _create(client)
    client.post("/api/v1/drives/m1/samples", json=run.batch(1))
    old = run.batch(0) | {"seq": 2}
    r = client.post("/api/v1/drives/m1/samples", json=old)
    assert r.status_code == 409
    assert r.json()["detail"].startswith("t0: ")


@pytest.mark.parametrize(
    ("change", "loc"),
    [
        ({"ia": [1.0, 2.0]}, ["body"]),  # lengths differ
        ({"dt": 0.0}, ["body", "dt"]),
        ({"va": []}, ["body", "va"]),
        ({"seq": -1}, ["body", "seq"]),
    ],
)
def test_bad_batch_is_refused_and_changes_nothing(
    client: TestClient, run: SyntheticRun, change: dict[str, object], loc: list[str]
) -> None:
    _create(client)
    client.post("/api/v1/drives/m1/samples", json=run.batch(0))
    before = client.get("/api/v1/drives/m1/estimate").json()
    r = client.post("/api/v1/drives/m1/samples", json=run.batch(1) | change)
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"][: len(loc)] == loc
    assert client.get("/api/v1/drives/m1/estimate").json() == before


def test_nan_sample_is_refused(client: TestClient, run: SyntheticRun) -> None:
    _create(client)
    body = json.dumps(run.batch(0)).replace('"va": [', '"va": [NaN, ', 1)
    body = body.replace('"ia": [', '"ia": [0.0, ', 1)
    r = client.post("/api/v1/drives/m1/samples", content=body,
                    headers={"content-type": "application/json"})  # fmt: skip
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"] == ["body", "va", 0]


def test_unknown_drive_is_404(client: TestClient, run: SyntheticRun) -> None:
    r = client.post("/api/v1/drives/nope/samples", json=run.batch(0))
    assert r.status_code == 404
    assert r.json() == {"detail": "drive 'nope' not found"}


def test_multi_drive_batches_are_all_or_nothing_on_unknown_drives(
    client: TestClient, run: SyntheticRun
) -> None:
    _create(client, "a")
    _create(client, "b")
    batches = [run.batch(0) | {"drive_id": "a"}, run.batch(0) | {"drive_id": "b"}]
    acks = client.post("/api/v1/samples", json=batches).json()
    assert [(a["drive_id"], a["accepted"]) for a in acks] == [("a", True), ("b", True)]
    bad = [run.batch(1) | {"drive_id": "a"}, run.batch(1) | {"drive_id": "zz"}]
    assert client.post("/api/v1/samples", json=bad).status_code == 404
    again = client.post("/api/v1/drives/a/samples", json=run.batch(1)).json()
    assert again["accepted"] is True  # seq 1 of drive a was not applied by the refused request


def test_history_downsampling_keeps_min_and_max(client: TestClient, run: SyntheticRun) -> None:
    _create(client)
    for seq in range(30):
        client.post("/api/v1/drives/m1/samples", json=run.batch(seq))
    params = {"start": T0, "end": T0 + 30.0, "max_points": 5}
    h = client.get("/api/v1/drives/m1/history", params=params).json()
    full = client.get("/api/v1/drives/m1/history",
                      params=params | {"max_points": 1000}).json()  # fmt: skip
    assert len(h["t"]) == 5
    assert sum(h["n"]) == 30 == len(full["t"])
    speeds = np.array(full["speed_rad_s_mean"])
    assert h["speed_rad_s_min"][0] == pytest.approx(speeds[: h["n"][0]].min())
    assert h["speed_rad_s_max"][0] == pytest.approx(speeds[: h["n"][0]].max())
    assert all(lo <= m <= hi for lo, m, hi in zip(h["speed_rad_s_min"], h["speed_rad_s_mean"],
                                                   h["speed_rad_s_max"], strict=True))  # fmt: skip


def test_history_can_carry_the_thermal_limits_of_each_bucket(
    client: TestClient, run: SyntheticRun
) -> None:
    from dcmonitor.physics import thermal

    _create(client)
    for seq in range(6):
        client.post("/api/v1/drives/m1/samples", json=run.batch(seq))
    params = {"start": T0, "end": T0 + 6.0, "max_points": 3}
    plain = client.get("/api/v1/drives/m1/history", params=params).json()
    h = client.get("/api/v1/drives/m1/history", params=params | {"limits": "true"}).json()
    assert "continuous_current_a" not in plain and len(h["t"]) == 3
    p = MotorParameters().at_ambient(20.0)
    for k in range(3):
        want = thermal.thermal_limits(p, h["current_rms_a_mean"][k], h["speed_rad_s_mean"][k],
                                      h["rise_k_mean"][k], 105.0)  # fmt: skip
        assert h["continuous_current_a"][k] == pytest.approx(want.continuous_current_a)
        assert h["short_time_current_600s_a"][k] == pytest.approx(want.short_time_current_600s_a)
        assert h["short_time_current_60s_a"][k] == pytest.approx(want.short_time_current_60s_a)
        assert h["continuous_current_a"][k] < h["short_time_current_600s_a"][k]


def test_unknown_query_parameter_is_refused_by_name(client: TestClient, run: SyntheticRun) -> None:
    _create(client)
    client.post("/api/v1/drives/m1/samples", json=run.batch(0))
    r = client.get("/api/v1/drives/m1/history", params={"max_point": 5})  # sic
    assert r.status_code == 422
    (err,) = r.json()["detail"]
    assert err["loc"] == ["query", "max_point"]
    assert "max_points" in err["msg"]  # the ones it takes are named
    assert client.get("/api/v1/drives", params={"limit": 1}).status_code == 422
    assert client.get("/api/v1/drives/m1/history", params={"max_points": 5}).status_code == 200


def test_history_as_csv_and_iso_times(client: TestClient, run: SyntheticRun) -> None:
    _create(client)
    client.post("/api/v1/drives/m1/samples", json=run.batch(0))
    r = client.get("/api/v1/drives/m1/history", params={
        "start": "2023-11-14T22:13:20+00:00", "end": T0 + 10, "format": "csv"})  # fmt: skip
    assert r.headers["content-type"].startswith("text/csv")
    lines = r.text.strip().splitlines()
    assert lines[0].startswith("t,n,temperature_c_mean,")
    assert len(lines) == 2
    bad = client.get("/api/v1/drives/m1/history", params={"start": "yesterday"})
    assert bad.status_code == 422
    assert bad.json() == {"detail": "start: not epoch seconds or ISO 8601 ('yesterday')"}


def test_restart_resumes_drives_state_and_seq(db_url: str, run: SyntheticRun) -> None:
    with api_client(db_url) as c:
        authorized(c)
        _create(c)
        for seq in range(5):
            c.post("/api/v1/drives/m1/samples", json=run.batch(seq))
        before = c.get("/api/v1/drives/m1/estimate").json()
    with api_client(db_url) as c:
        authorized(c)
        after = c.get("/api/v1/drives/m1/estimate").json()
        # The same state, flagged as restored and a prediction until current flows again.
        changed = {"start": "checkpoint", "resumed": True, "observable": False}
        assert after == before | changed
        assert before["start"] == "new" and before["observable"] is True
        dup = c.post("/api/v1/drives/m1/samples", json=run.batch(4)).json()
        assert dup["duplicate"] is True
        nxt = c.post("/api/v1/drives/m1/samples", json=run.batch(5)).json()
        assert nxt["accepted"] is True
        assert nxt["estimate"]["resumed"] is False and nxt["estimate"]["observable"] is True
        assert c.get("/api/v1/drives/m1/ingest").json() | {"last_t": None} == {
            "drive_id": "m1",
            "last_seq": 5,
            "batches": 6,
            "samples": 6000,
            "last_t": None,
        }


@pytest.mark.parametrize("snapshot", ['{"version": 99}', '{"version": 1, "x": [1', "[1, 2]",
                                      '{"x": null}'])  # fmt: skip
def test_corrupt_checkpoint_starts_the_drive_hot_not_cold(
    db_url: str, run: SyntheticRun, snapshot: str
) -> None:
    import sqlite3

    with api_client(db_url) as c:
        authorized(c)
        _create(c)
        c.post("/api/v1/drives/m1/samples", json=run.batch(0))
    conn = sqlite3.connect(db_url.removeprefix("sqlite:///"))
    conn.execute("UPDATE checkpoints SET snapshot = ?", (snapshot,))
    conn.commit()
    conn.close()
    with api_client(db_url) as c:  # the service starts
        authorized(c)
        r = c.post("/api/v1/drives/m1/samples", json=run.batch(1))
        assert r.status_code == 200
        assert r.json()["estimate"]["temperature_rise_k"] > 50.0  # from the 80 K warning rise
        assert r.json()["estimate"]["start"] == "hot"  # flagged, for as long as it runs
        assert c.post("/api/v1/drives/m1/samples", json=run.batch(1)).json()["duplicate"]


def test_oversized_batch_is_refused(db_url: str, run: SyntheticRun) -> None:
    with api_client(db_url, max_batch_samples=500) as c:
        authorized(c)
        _create(c)
        r = c.post("/api/v1/drives/m1/samples", json=run.batch(0))
        assert r.status_code == 422
        assert r.json() == {"detail": "va: 1000 samples exceed max_batch_samples (500)"}
        assert c.get("/api/v1/drives/m1/estimate").status_code == 404  # nothing applied


def test_older_seq_never_applied_is_a_conflict(client: TestClient, run: SyntheticRun) -> None:
    _create(client)
    client.post("/api/v1/drives/m1/samples", json=run.batch(2))
    r = client.post("/api/v1/drives/m1/samples", json=run.batch(1))
    assert r.status_code == 409
    assert r.json() == {"detail": "seq: 1 is older than the last applied 2 and was never applied"}
    assert client.post("/api/v1/drives/m1/samples", json=run.batch(2)).json()["duplicate"]


def test_multi_drive_list_is_checked_whole_before_any_is_applied(
    client: TestClient, run: SyntheticRun
) -> None:
    _create(client, "a")
    bad = [run.batch(1) | {"drive_id": "a"}, run.batch(0) | {"drive_id": "a", "seq": 2}]
    r = client.post("/api/v1/samples", json=bad)
    assert r.status_code == 409
    assert client.get("/api/v1/drives/a/estimate").status_code == 404  # seq 1 not applied


def test_absurd_samples_leave_a_sane_state(client: TestClient) -> None:
    _create(client)
    body = {"seq": 0, "t0": T0, "dt": 0.001, "va": [1e5, -1e5] * 500, "ia": [-1e5, 1e5] * 500}
    est = client.post("/api/v1/drives/m1/samples", json=body).json()["estimate"]
    assert -200.0 < est["temperature_rise_k"] < 2000.0
    assert abs(est["speed_rad_s"]) < 1e5
    too_big = body | {"seq": 1, "t0": T0 + 10, "va": [2e5] * 1000}
    r = client.post("/api/v1/drives/m1/samples", json=too_big)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "va", 0]


def test_the_service_runs_on_postgresql(run: SyntheticRun) -> None:
    """The same API on the PostgreSQL store: ingest, history, and a restart that resumes."""
    from serving import pg_schema

    with pg_schema() as url:
        with api_client(url) as c:
            authorized(c)
            _create(c)
            for seq in range(5):
                assert c.post("/api/v1/drives/m1/samples", json=run.batch(seq)).status_code == 200
            before = c.get("/api/v1/drives/m1/estimate").json()
            h = c.get("/api/v1/drives/m1/history", params={"start": T0, "end": T0 + 5}).json()
            assert sum(h["n"]) == 5
        with api_client(url) as c:
            authorized(c)
            after = c.get("/api/v1/drives/m1/estimate").json()
            assert after["temperature_rise_k"] == before["temperature_rise_k"]
            assert after["start"] == "checkpoint"
            assert c.post("/api/v1/drives/m1/samples", json=run.batch(4)).json()["duplicate"]
