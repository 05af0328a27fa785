"""Gateway emulator: simulated drives streaming to a dcmonitor service as real gateways do.

Each drive runs the thyristor drive plant in real time at 1 kHz, measures it
through the gateway's ADC chain, and posts a batch of interval means every
``batch_s`` seconds, over HTTP batches or a WebSocket, retrying a batch until
it is acknowledged. The demo motor is the paper's with a thermal capacity of
900 J/K instead of 18 000 (a time constant of minutes, not an hour), so a
newcomer sees drives heat within minutes on real, simulated data.
"""

from __future__ import annotations

import json
import threading
import time
import urllib.error
import urllib.request
from dataclasses import dataclass
from typing import Any

import numpy as np
from websockets.sync.client import connect

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.plant import Converter, PlantParameters
from dcmonitor.simulation.scenarios import (
    PAPER_LOAD_NM_S,
    erratic_schedule,
    growing_press_schedule,
)
from dcmonitor.simulation.schedule import Segment
from dcmonitor.simulation.simulator import PlantStream, measure

DEMO_MOTOR = MotorParameters(H=900.0)
FS_HZ = 1000


@dataclass(frozen=True)
class DemoDrive:
    id: str
    name: str
    segments: list[Segment]
    choke_h: float
    transport: str  # "http" or "ws"
    #: The drive's motor (the demo's fast-heating one unless a drive needs a real one).
    motor: MotorParameters = DEMO_MOTOR


def demo_fleet(n: int = 7) -> list[DemoDrive]:
    """``n`` drives (7 kinds, repeated): steady, erratic (a new setpoint and load every
    20-90 s from the start), overheating, stopped, light, torque, and a press whose duty
    grows after 3 min (its forecast turns from safe to trip)."""
    kinds = [
        ("mill", [Segment(0.0, speed_ref_rad_s=86.0, load_nm_s_per_rad=PAPER_LOAD_NM_S)], 0.15),
        (
            "extruder",
            erratic_schedule(7, 24 * 3600.0, hold_s=(20.0, 90.0), stop_s=(20.0, 60.0)),
            0.0,
        ),
        ("hoist", [Segment(0.0, speed_ref_rad_s=15.0, load_nm=11.0)], 0.0),  # overheats
        ("pump", [Segment(0.0, enabled=False)], 0.0),  # stopped
        ("fan", [Segment(0.0, speed_ref_rad_s=100.0, load_nm_s_per_rad=0.01)], 0.0),
        ("conveyor", [Segment(0.0, speed_ref_rad_s=50.0, load_nm=6.0)], 0.15),
        ("press", growing_press_schedule(24 * 3600.0), 0.15),
    ]
    out = []
    for k in range(n):
        kind, segs, choke = kinds[k % len(kinds)]
        # The press has the paper's motor (an hour's thermal time constant): its forecast
        # says "trip" minutes after its duty grows, hours before its temperature would.
        motor = MotorParameters() if kind == "press" else DEMO_MOTOR
        out.append(DemoDrive(f"{kind}-{k + 1}", f"{kind} {k + 1}", segs, choke,
                             "ws" if k % 2 else "http", motor))  # fmt: skip
    return out


def _request(
    method: str, url: str, body: Any | None = None, token: str | None = None
) -> tuple[int, Any]:
    data = None if body is None else json.dumps(body).encode()
    headers = {"content-type": "application/json"}
    if token:
        headers["authorization"] = f"Bearer {token}"
    req = urllib.request.Request(url, data=data, method=method, headers=headers)
    try:
        with urllib.request.urlopen(req, timeout=10) as resp:
            return resp.status, json.loads(resp.read() or b"null")
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read() or b"null")


def wait_for(base_url: str, timeout_s: float = 60.0) -> None:
    """Block until the service answers."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            _request("GET", f"{base_url}/openapi.json")
            return
        except (urllib.error.URLError, ConnectionError):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


class GatewayEmulator:
    """Streams one simulated drive to the service until ``stop`` is set."""

    def __init__(self, base_url: str, drive: DemoDrive, stop: threading.Event,
                 batch_s: float = 0.5, seed: int = 1, token: str | None = None,
                 admin_token: str | None = None) -> None:  # fmt: skip
        """``token`` writes the samples (a gateway or admin token); ``admin_token``, if
        given, creates the drive when it does not exist yet."""
        self.base = base_url
        self.token = token
        self.admin_token = admin_token or token
        self.batch_s = batch_s
        self.drive = drive
        self.stop = stop
        self.n = int(batch_s * FS_HZ)
        plant = PlantParameters(motor=drive.motor, converter=Converter(choke_h=drive.choke_h))
        self.gateway = plant.gateway
        self.plant = PlantStream(plant, drive.segments, FS_HZ)
        self.rng = np.random.default_rng(seed)
        self.seq = 0
        self.t_start = time.time()

    def ensure_drive(self) -> None:
        status, _ = _request("GET", f"{self.base}/api/v1/drives/{self.drive.id}",
                             token=self.admin_token)  # fmt: skip
        if status == 404:
            # The simulated motor starts at ambient: the admin's word is true here.
            body = {"id": self.drive.id, "name": self.drive.name,
                    "motor": self.drive.motor.model_dump(),
                    "estimator": {"current_clip_a": 24.9}, "cold_at_creation": True}  # fmt: skip
            _request("POST", f"{self.base}/api/v1/drives", body, token=self.admin_token)

    def next_batch(self) -> dict[str, Any]:
        t, va, ia = self.plant.advance(self.n)
        gw = self.gateway
        va = measure(va, gw.voltage_noise_v, gw.voltage_range_v, gw.adc_bits, self.rng)
        ia = measure(ia, gw.current_noise_a, gw.current_range_a, gw.adc_bits, self.rng)
        # seq: the batch's index in gateway time, so consecutive batches have consecutive
        # seqs and a restarted emulator carries on where it stopped.
        self.seq = int(round((self.t_start + float(t[0])) / self.batch_s))
        batch = {"seq": self.seq, "t0": self.t_start + float(t[0]), "dt": 1.0 / FS_HZ,
                 "va": va.round(4).tolist(), "ia": ia.round(5).tolist()}  # fmt: skip
        return batch

    def _pace(self) -> None:
        due = self.t_start + self.plant.k / FS_HZ
        delay = due - time.time()
        if delay > 0:
            self.stop.wait(delay)

    def run(self) -> None:
        self.ensure_drive()
        if self.drive.transport == "ws":
            self._run_ws()
        else:
            self._run_http()

    def _run_http(self) -> None:
        url = f"{self.base}/api/v1/drives/{self.drive.id}/samples"
        while not self.stop.is_set():
            batch = self.next_batch()
            while not self.stop.is_set():  # retry until acknowledged
                try:
                    status, _ = _request("POST", url, batch, token=self.token)
                    if status < 500:
                        break
                except (urllib.error.URLError, ConnectionError):
                    pass
                self.stop.wait(1.0)
            self._pace()

    def _run_ws(self) -> None:
        url = self.base.replace("http", "ws", 1) + f"/api/v1/drives/{self.drive.id}/stream"
        pending: dict[str, Any] | None = None
        while not self.stop.is_set():
            try:
                headers = {"authorization": f"Bearer {self.token}"} if self.token else None
                with connect(url, additional_headers=headers) as ws:
                    while not self.stop.is_set():
                        batch = pending or self.next_batch()
                        pending = batch
                        ws.send(json.dumps(batch))
                        json.loads(ws.recv(timeout=30))
                        pending = None
                        self._pace()
            except Exception:  # the connection dropped: reconnect and resend
                self.stop.wait(1.0)


def run_fleet(base_url: str, n: int, stop: threading.Event, admin_token: str | None = None,
              gateway_tokens: dict[str, str] | None = None) -> list[threading.Thread]:  # fmt: skip
    """Start ``n`` emulated gateways in daemon threads once the service answers.

    Each streams with its drive's token from ``gateway_tokens`` (else ``admin_token``);
    ``admin_token`` creates the drives that do not exist yet.
    """
    tokens = gateway_tokens or {}

    def start() -> None:
        wait_for(base_url)
        for k, drive in enumerate(demo_fleet(n)):
            em = GatewayEmulator(base_url, drive, stop, seed=k + 1,
                                 token=tokens.get(drive.id, admin_token),
                                 admin_token=admin_token)  # fmt: skip
            threading.Thread(target=em.run, name=f"gw-{drive.id}", daemon=True).start()

    th = threading.Thread(target=start, name="fleet", daemon=True)
    th.start()
    return [th]
