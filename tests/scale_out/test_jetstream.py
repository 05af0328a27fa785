"""Scale-out on NATS JetStream with real processes: batches acknowledged by the stream
are applied exactly once, whatever happens to the workers and the NATS server."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from websockets.sync.client import connect

from cluster import Cluster
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.service import checkpoint, ingest
from dcmonitor.service.batch import Batch
from dcmonitor.service.forecast import duty_forecast, forecast_motor
from dcmonitor.service.runtime import DriveRuntime
from dcmonitor.service.schemas import DriveConfig, Estimate
from dcmonitor.service.settings import Settings
from dcmonitor.simulation.plant import Converter, PlantParameters
from dcmonitor.simulation.ripple_plant import SyntheticRun, synthetic_run
from dcmonitor.simulation.scenarios import PAPER_LOAD_NM_S
from dcmonitor.simulation.schedule import Segment
from dcmonitor.simulation.simulator import simulate

DRIVES = [f"s{k}" for k in range(6)]
N_BATCHES = 24
N = 250  # samples per batch (0.25 s at 1 kHz)


@pytest.fixture(scope="module")
def run() -> SyntheticRun:
    return synthetic_run(MotorParameters(), N_BATCHES * N / 1000.0, noise_seed=41)


def _create(node: Any) -> None:
    for d in DRIVES:
        r = node.http.post("/api/v1/drives", json={"id": d, "cold_at_creation": False})
        assert r.status_code == 201, r.text


def _send(node: Any, run: SyntheticRun, seqs: range) -> list[dict[str, Any]]:
    acks = []
    for seq in seqs:
        for d in DRIVES:
            r = node.http.post(f"/api/v1/drives/{d}/samples", json=run.batch(seq, n=N))
            assert r.status_code == 200, r.text
            acks.append(r.json())
    return acks


def _applied(cluster: Cluster, batches: int) -> bool:
    stats = [cluster.store.ingest_stats(d) for d in DRIVES]
    return all(s is not None and s.batches >= batches for s in stats)


def _undisturbed_state(run: SyntheticRun) -> np.ndarray:
    """The filter's state after every batch, applied in this process without a stream."""
    rt = DriveRuntime.build("x", DriveConfig(cold_at_creation=False))
    every = Settings().history_resolution_s
    for seq in range(N_BATCHES):
        b = run.batch(seq, n=N)
        batch = Batch(seq, float(b["t0"]), float(b["dt"]), np.array(b["va"]), np.array(b["ia"]))
        ingest.apply(rt, batch, every, checkpoint.compose(rt))
        rt.mark_applied(seq)
    return np.asarray(rt.estimator.state)


def test_a_worker_killed_under_load_loses_nothing_and_applies_nothing_twice(
    cluster: Cluster, run: SyntheticRun
) -> None:
    node = cluster.node()
    for _ in range(3):
        cluster.worker()
    cluster.wait_for("the partitions shared by the three workers", lambda: (
        len(o := cluster.owned_partitions()) == 8 and len(set(o.values())) == 3))  # fmt: skip
    _create(node)
    acks = _send(node, run, range(0, 8))
    assert all(a["stream_seq"] is not None and a["duplicate"] is False for a in acks)
    cluster.wait_for("the first batches applied", lambda: _applied(cluster, 4))
    sender = threading.Thread(target=_send, args=(node, run, range(8, N_BATCHES)))
    sender.start()
    victim = cluster.workers[0]
    victim.kill()  # kill -9 while batches keep coming
    sender.join(timeout=120)
    cluster.wait_for("every batch applied", lambda: _applied(cluster, N_BATCHES), 90.0)
    want = _undisturbed_state(run)
    for d in DRIVES:
        stats = cluster.store.ingest_stats(d)
        assert stats is not None
        assert (stats.last_seq, stats.batches, stats.samples) == (N_BATCHES - 1, N_BATCHES,
                                                                  N_BATCHES * N)  # fmt: skip
        cp = cluster.store.checkpoint(d)
        assert cp is not None and cp[0] == N_BATCHES - 1
        # The same state, bit for bit, as without the stream and without the failure.
        assert np.array_equal(np.asarray(cp[1]["x"]), want), d
    # The survivors take the dead worker's partitions, those without drives too (their
    # leases run out on their own, not when a batch comes).
    cluster.wait_for("the dead worker's partitions taken", lambda: len(set(
        cluster.owned_partitions().values())) == 2, 30.0)  # fmt: skip


def test_a_batch_retried_on_another_node_is_applied_once(
    cluster: Cluster, run: SyntheticRun
) -> None:
    a, b = cluster.node(), cluster.node()
    cluster.worker()
    _create(a)
    first = a.http.post("/api/v1/drives/s0/samples", json=run.batch(0, n=N)).json()
    again = b.http.post("/api/v1/drives/s0/samples", json=run.batch(0, n=N)).json()
    assert first["duplicate"] is False and again["duplicate"] is True
    assert again["stream_seq"] == first["stream_seq"]  # the stream holds it once
    b.http.post("/api/v1/drives/s0/samples", json=run.batch(1, n=N))
    cluster.wait_for("both batches applied", lambda: (
        (s := cluster.store.ingest_stats("s0")) is not None and s.batches == 2))  # fmt: skip
    stats = cluster.store.ingest_stats("s0")
    assert stats is not None and (stats.last_seq, stats.samples) == (1, 2 * N)


def test_a_node_started_after_the_data_stopped_shows_every_drives_estimate(
    cluster: Cluster, run: SyntheticRun
) -> None:
    """A node that starts when no more batches come (a plant at rest, a node replaced)
    knows each drive's estimate from the checkpoints its worker committed."""
    node = cluster.node()
    cluster.worker()
    _create(node)
    _send(node, run, range(0, 12))  # 3 s: history rows for a forecast
    cluster.wait_for("the batches applied", lambda: _applied(cluster, 12))
    last_t = float(run.batch(11, n=N)["t0"]) + (N - 1) * 0.001  # type: ignore[arg-type]

    def estimates() -> dict[str, Any]:
        return {d: node.http.get(f"/api/v1/drives/{d}/estimate").json() for d in DRIVES}

    cluster.wait_for("the last batch's estimates live on the node", lambda: all(
        abs(e["t"] - last_t) < 1e-6 for e in estimates().values()))  # fmt: skip
    want = estimates()
    late = cluster.node()
    with connect(f"{late.ws_url}/api/v1/live", additional_headers=late.headers) as ws:
        first = json.loads(ws.recv())
    got = {e["drive_id"]: e for e in first["estimates"]}
    assert sorted(got) == DRIVES
    # The checkpoint's estimate: the filter's state and limits of the last batch, marked as
    # restored from a checkpoint (no samples since it, so not observable).
    origin = {"start", "resumed", "observable"}
    for d in DRIVES:
        assert {k: v for k, v in got[d].items() if k not in origin} == {
            k: v for k, v in want[d].items() if k not in origin
        }
        assert (got[d]["start"], got[d]["resumed"], got[d]["observable"]) == (
            "checkpoint", True, False)  # fmt: skip
    forecasts = late.http.get("/api/v1/forecasts", params={"window_s": 60}).json()
    assert sorted(f["drive_id"] for f in forecasts) == DRIVES


def test_a_cold_calibration_by_the_worker_reaches_the_api_nodes(cluster: Cluster) -> None:
    """The worker calibrates Ra0 on the first run of a drive created cold and records it:
    the API node follows the record (its forecast is the calibrated motor's), and the worker
    keeps the drive's runtime rather than adopting it afresh; the API node says where the
    calibration stands."""
    plant = PlantParameters(motor=MotorParameters(Ra0=3.43 * 1.06),
                            converter=Converter(choke_h=0.15))  # fmt: skip
    segs = [Segment(0.0, speed_ref_rad_s=86.0, load_nm_s_per_rad=PAPER_LOAD_NM_S)]
    sim = simulate(plant, segs, 400.0)
    node = cluster.node()
    cluster.worker()
    r = node.http.post("/api/v1/drives", json={"id": "m1", "cold_at_creation": True})
    assert r.status_code == 201
    t0, per = time.time() - 430.0, 10_000
    starts = range(0, sim.t.size, per)
    for k, lo in enumerate(starts):
        part = slice(lo, lo + per)
        r = node.http.post("/api/v1/drives/m1/samples", json={
            "seq": k, "t0": t0 + float(sim.t[lo]), "dt": 0.001,
            "va": sim.va[part].tolist(), "ia": sim.ia[part].tolist()})  # fmt: skip
        assert r.status_code == 200, r.text
    n = len(starts)
    cluster.wait_for("the run applied", lambda: (
        (s := cluster.store.ingest_stats("m1")) is not None and s.batches == n))  # fmt: skip
    rec = cluster.store.get_drive("m1")
    assert rec is not None
    config = DriveConfig.model_validate(rec.config)
    assert config.motor.Ra0 == pytest.approx(3.43 * 1.06, rel=0.006)  # calibrated, recorded
    # The API node, which never ran the calibration, reads its state from the stored events.
    st = node.http.get("/api/v1/drives/m1/calibration").json()
    assert st["state"] == "calibrated" and st["factor"] == pytest.approx(1.06, abs=0.006)
    last_t = t0 + float(sim.t[-1])
    cluster.wait_for("the last estimate on the node", lambda: abs(
        node.http.get("/api/v1/drives/m1/estimate").json()["t"] - last_t) < 1e-6)  # fmt: skip
    est = Estimate.model_validate(node.http.get("/api/v1/drives/m1/estimate").json())
    assert est.start == "new"  # the worker kept its runtime through the calibration
    rows = cluster.store.duty("m1", est.t - 300.0, est.t)
    mine = duty_forecast(forecast_motor(config, est), config.ambient_c, config.limits, est,
                         rows, 300.0, trajectory=False)  # fmt: skip
    got = node.http.get("/api/v1/drives/m1/forecast", params={"window_s": 300}).json()
    assert got["t"] == est.t
    assert got["cycle_peak_rise_k"] == pytest.approx(mine["cycle_peak_rise_k"], rel=1e-12)


def test_a_batch_the_worker_refuses_is_recorded_not_dropped(
    cluster: Cluster, run: SyntheticRun
) -> None:
    """The ingest node cannot judge time order; the worker does, after the ack: the refusal
    is a data event of the drive, and the drive's counters are unchanged by it."""
    node = cluster.node()
    cluster.worker()
    _create(node)
    _send(node, run, range(0, 3))
    back = run.batch(1, n=N) | {"seq": 7}  # a new seq whose samples go back in time
    assert node.http.post("/api/v1/drives/s0/samples", json=back).status_code == 200
    _send(node, run, range(3, 4))
    cluster.wait_for("the batches after it applied", lambda: _applied(cluster, 4))
    events = cluster.store.events("s0", 0.0, 2e9)
    refused = [e for e in events if e.kind == "batch_refused"]
    assert len(refused) == 1 and refused[0].detail["seq"] == 7
    assert refused[0].detail["status"] == 409 and "t0" in refused[0].detail["message"]
    stats = cluster.store.ingest_stats("s0")
    assert stats is not None and (stats.last_seq, stats.batches) == (3, 4)


def test_a_drive_made_anew_under_its_id_gets_none_of_the_former_drives_batches(
    cluster: Cluster, run: SyntheticRun
) -> None:
    """The former s0's batches wait in the stream (no worker yet) when node A deletes the
    drive and node B creates it anew; the new s0's gateway starts again at seq 0, within
    the stream's duplicate window, through B and then A. The worker applies the new
    drive's batches only: the former's are recorded as refused on it, not applied, and
    the new seqs are not taken for the former's duplicates."""
    a, b = cluster.node(), cluster.node()
    _create(a)
    _send(a, run, range(0, 3))
    assert a.http.delete("/api/v1/drives/s0").status_code == 204
    r = b.http.post("/api/v1/drives", json={"id": "s0", "cold_at_creation": False})
    assert r.status_code == 201, r.text
    created = r.json()["created_at"]

    def new_batch(seq: int) -> dict[str, Any]:  # later samples: told apart in the history
        return run.batch(seq + 10, n=N) | {"seq": seq}

    acks = [b.http.post("/api/v1/drives/s0/samples", json=new_batch(seq)) for seq in (0, 1)]
    time.sleep(1.0)  # node A hears of the change (dcm.drives.changed) and looks it up again
    acks.append(a.http.post("/api/v1/drives/s0/samples", json=new_batch(2)))
    assert all(r.status_code == 200 and r.json()["duplicate"] is False for r in acks)
    cluster.worker()
    cluster.wait_for("every drive's batches applied", lambda: _applied(cluster, 3))
    stats = cluster.store.ingest_stats("s0")
    assert stats is not None and (stats.last_seq, stats.batches, stats.samples) == (2, 3, 3 * N)
    rows = cluster.store.history("s0", 0.0, 2e9)
    assert rows and min(r.t for r in rows) >= new_batch(0)["t0"]  # nothing of the former's
    events = [e for e in cluster.store.events("s0", 0.0, 2e9) if e.kind == "batch_refused"]
    assert sorted(e.detail["seq"] for e in events) == [0, 1, 2]
    assert all(e.detail["status"] == 409 and repr(created) in e.detail["message"]
               for e in events)  # fmt: skip
    other = cluster.store.ingest_stats("s1")
    assert other is not None and (other.last_seq, other.batches) == (2, 3)


def test_an_api_node_asks_the_drives_worker_for_its_waveform_and_to_calibrate(
    cluster: Cluster, run: SyntheticRun
) -> None:
    """What only the drive's runtime knows or can do goes to the worker that owns it."""
    node = cluster.node()
    cluster.worker()
    _create(node)
    _send(node, run, range(0, 3))
    cluster.wait_for("the batches applied", lambda: _applied(cluster, 3))
    wave = node.http.get("/api/v1/drives/s0/waveform")
    assert wave.status_code == 200, wave.text
    w = wave.json()
    assert 0 < len(w["t"]) == len(w["va"]) == len(w["ia"]) == len(w["ia_hat"])
    assert w["t"][-1] == pytest.approx(run.batch(2, n=N)["t0"] + (N - 1) * 0.001)
    cold = node.http.post("/api/v1/drives/s0/cold")  # the worker arms its calibrator
    assert cold.status_code == 202 and cold.json()["calibration"] == "armed"
    assert node.http.get("/api/v1/drives/nope/waveform").status_code == 404
    cluster.workers[0].stop()  # its partitions handed back, and nobody to take them
    gone = node.http.get("/api/v1/drives/s0/waveform")
    assert gone.status_code == 503 and "retry" in gone.json()["detail"]


def test_a_drive_is_commissioned_from_its_own_samples_through_an_api_node(
    cluster: Cluster,
) -> None:
    """The raw samples live in the drive's worker. An API node asks it which span it
    holds and fetches a 200 s span of a no-load test in parts (each within NATS's
    message limit), after a reconfiguration on the node (which the worker follows
    without losing them); a span it does not hold is a 422 naming the field."""
    from dcmonitor.simulation import commissioning_tests as ct
    from dcmonitor.simulation import family

    node = cluster.node()
    cluster.worker()
    assert node.http.post("/api/v1/drives", json={"id": "m1"}).status_code == 201
    plant = family.plant(0)
    nl = ct.no_load(plant, 0)
    t0 = time.time() - 300.0
    batches = range(0, nl.sim.t.size, 10_000)
    for k, lo in enumerate(batches):
        part = slice(lo, lo + 10_000)
        r = node.http.post("/api/v1/drives/m1/samples", json={
            "seq": k, "t0": t0 + float(nl.sim.t[lo]), "dt": 0.001,
            "va": nl.sim.va[part].tolist(), "ia": nl.sim.ia[part].tolist()})  # fmt: skip
        assert r.status_code == 200, r.text
    n = len(batches)
    cluster.wait_for("the test applied", lambda: (
        (s := cluster.store.ingest_stats("m1")) is not None and s.batches == n))  # fmt: skip
    motor = node.http.get("/api/v1/drives/m1").json()["motor"] | {
        "Ra0": plant.motor.Ra0, "La": plant.motor.La}  # fmt: skip
    assert node.http.patch("/api/v1/drives/m1", json={"motor": motor}).status_code == 200
    time.sleep(1.0)  # the worker follows the record (dcm.drives.changed)
    held = node.http.get("/api/v1/drives/m1/commissioning/raw").json()
    assert held["start"] == pytest.approx(t0 + 0.001)
    assert held["end"] == pytest.approx(t0 + 200.0)
    k = int(np.flatnonzero(np.isfinite(nl.speed_rad_s))[0])
    reading = {"t": t0 + float(nl.sim.t[k]), "speed_rad_s": float(nl.speed_rad_s[k])}
    test = {"kind": "no-load", "name": "this morning", "readings": [reading],
            "span": {"start": held["start"], "end": held["end"]}}  # fmt: skip
    r = node.http.post("/api/v1/drives/m1/commissioning/proposal", json={"tests": [test]})
    assert r.status_code == 200, r.text
    proposed = r.json()["proposed"]["motor"]
    assert proposed["ke"] == pytest.approx(plant.motor.ke, rel=0.01)
    assert proposed["J"] == pytest.approx(plant.motor.J, rel=0.1)
    test["span"] = {"start": t0 - 1000.0, "end": held["end"]}
    r = node.http.post("/api/v1/drives/m1/commissioning/proposal", json={"tests": [test]})
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == ["body", "tests", 0, "span", "start"]


def test_batches_acknowledged_before_nats_is_killed_are_applied_after_its_restart(
    cluster: Cluster, run: SyntheticRun
) -> None:
    node = cluster.node()
    _create(node)
    acks = _send(node, run, range(0, 5))  # no worker yet: they wait in the stream
    assert len(acks) == 5 * len(DRIVES)
    cluster.nats.kill()
    r = node.http.post("/api/v1/drives/s0/samples", json=run.batch(5, n=N))
    # Not acknowledged while the stream is down. A 503 means "not known to be durable":
    # the client may still deliver it once NATS is back, and the gateway's retry of the
    # same seq is then a duplicate, never applied twice.
    assert r.status_code == 503
    cluster.nats.start()  # the same port and files
    cluster.worker()
    for _ in range(50):
        r = node.http.post("/api/v1/drives/s0/samples", json=run.batch(5, n=N))
        if r.status_code == 200:
            break
    assert r.status_code == 200, r.text
    cluster.wait_for("the acknowledged batches applied", lambda: _applied(cluster, 5), 90.0)
    cluster.wait_for("the retried batch applied", lambda: (
        (s := cluster.store.ingest_stats("s0")) is not None and s.batches == 6))  # fmt: skip
    for d in DRIVES:
        stats = cluster.store.ingest_stats(d)
        want = (5, 6) if d == "s0" else (4, 5)
        assert stats is not None and (stats.last_seq, stats.batches) == want


def test_a_worker_with_another_partition_count_refuses_to_start(cluster: Cluster) -> None:
    """Nodes and workers that disagree on the partitions would split a drive's batches
    between two workers: the stream remembers the count, and a stranger stops at once."""
    cluster.node()  # makes the stream for 8 partitions
    exe = str(Path(sys.executable).parent / "dcmonitor")
    out = subprocess.run([exe, "worker"], env=cluster.env | {"DCMONITOR_PARTITIONS": "4"},
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert out.returncode != 0
    assert "partitions: 4" in out.stderr and "DCMONITOR_PARTITIONS" in out.stderr


def _applying(cluster: Cluster, run: SyntheticRun, batches: int) -> tuple[Any, Any]:
    """A node and a worker, the drives created and their first ``batches`` applied."""
    node = cluster.node()
    _create(node)
    worker = cluster.worker()
    _send(node, run, range(0, batches))
    cluster.wait_for("the first batches applied", lambda: _applied(cluster, batches), 90.0)
    return node, worker


def _lose_nats_files(cluster: Cluster) -> None:
    """kill -9 and start again without its files (the disk lost)."""
    cluster.nats.kill()
    shutil.rmtree(cluster.nats.store_dir)
    cluster.nats.start()


def test_a_stream_made_anew_after_nats_lost_its_files_is_applied_from_its_start(
    cluster: Cluster, run: SyntheticRun
) -> None:
    """A NATS server that lost its files makes the stream and the lease bucket anew, which
    number messages and lease revisions from 1 again. The workers must neither skip the new
    stream's batches as applied (PostgreSQL's positions are the old stream's) nor be
    fenced for good by the old epochs."""
    node, worker = _applying(cluster, run, 4)
    worker.stop()
    node.stop()
    _lose_nats_files(cluster)
    node.start()  # it makes the stream anew
    cluster.worker()
    _send(node, run, range(4, 8))
    cluster.wait_for("the new stream's batches applied", lambda: _applied(cluster, 8), 90.0)
    for d in DRIVES:
        stats = cluster.store.ingest_stats(d)
        assert stats is not None and (stats.last_seq, stats.batches) == (7, 8)


def _send_retrying(node: Any, run: SyntheticRun, seqs: range) -> None:
    """As a gateway does: a 503 (NATS reconnecting) is sent again, for up to 30 s."""
    for seq in seqs:
        for d in DRIVES:
            deadline = time.monotonic() + 30.0
            while True:
                r = node.http.post(f"/api/v1/drives/{d}/samples", json=run.batch(seq, n=N))
                if r.status_code == 200 or time.monotonic() > deadline:
                    break
                assert r.status_code == 503, r.text
                time.sleep(0.2)
            assert r.status_code == 200, r.text


def test_running_nodes_and_workers_make_a_lost_stream_anew(
    cluster: Cluster, run: SyntheticRun
) -> None:
    """NATS comes back without its files while the processes keep running. First with no
    worker up: the node's next publish finds no stream and makes it anew. Then with a
    worker running through the loss: it makes the lease bucket anew and claims its
    partitions on the new stream's identity. Every batch acknowledged is applied."""
    node, first = _applying(cluster, run, 2)
    first.stop()
    _lose_nats_files(cluster)
    _send_retrying(node, run, range(2, 4))  # only the node can make the stream now
    cluster.worker()
    cluster.wait_for("the batches since applied", lambda: _applied(cluster, 4), 90.0)
    _lose_nats_files(cluster)  # again, the worker running
    _send_retrying(node, run, range(4, 8))
    cluster.wait_for("the new stream's batches applied", lambda: _applied(cluster, 8), 90.0)
    for d in DRIVES:
        stats = cluster.store.ingest_stats(d)
        assert stats is not None and (stats.last_seq, stats.batches) == (7, 8)
