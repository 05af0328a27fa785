"""The OPC UA server of a real `dcmonitor serve`, read by asyncua's client as a PLC or a
SCADA would: over Basic256Sha256 Sign & Encrypt, as a token's user.

Samples are stamped relative to now and streamed in real time (0.2 s batches), as a
gateway does: an estimate's age decides its OPC UA status.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import time
from collections.abc import Coroutine, Iterator
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC
from pathlib import Path
from typing import Any, TypeVar

import httpx2 as httpx
import numpy as np
import pytest
from asyncua import Client, ua
from asyncua.crypto.cert_gen import setup_self_signed_certificate
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256
from asyncua.ua.uaerrors import UaError, UaStatusCodeError
from cryptography.x509.oid import ExtendedKeyUsageOID

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.service.opcua.variables import NAMESPACE_URI, QUANTITIES, values
from dcmonitor.simulation.ripple_plant import synthetic_run
from serving import ServeProcess, free_port

STALE_S = 4.0
BATCH_S = 0.2  # a gateway's batch: 200 interval means at 1 kHz
RUN = synthetic_run(MotorParameters(), 30.0, noise_seed=3)
CLIENT_URI = "urn:dcmonitor:test-client"
T = TypeVar("T")


class Plant:
    """The service with its OPC UA server, and what a client needs to log in."""

    def __init__(self, tmp: Path) -> None:
        self.ua_url = f"opc.tcp://127.0.0.1:{free_port()}/dcmonitor"
        self.cert_dir = tmp / "opcua"
        self.server = ServeProcess(tmp / "plant.db", DCMONITOR_OPCUA_URL=self.ua_url,
                                   DCMONITOR_OPCUA_CERT_DIR=str(self.cert_dir),
                                   DCMONITOR_OPCUA_STALE_S=str(STALE_S))  # fmt: skip
        self.viewer = self.server.token("viewer")
        self.client_key, self.client_cert = tmp / "client-key.pem", tmp / "client-cert.der"
        run_async(setup_self_signed_certificate(
            self.client_key, self.client_cert, CLIENT_URI, "localhost",
            [ExtendedKeyUsageOID.CLIENT_AUTH], {"commonName": "test client"}))  # fmt: skip

    def start(self) -> Plant:
        """The service, once its OPC UA port listens too (in a sharded service the first
        process opens it; another may answer HTTP a moment before)."""
        self.server.start()
        port = int(self.ua_url.rsplit(":", 1)[1].split("/", 1)[0])
        deadline = time.monotonic() + 30
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                return self
            except OSError:
                assert time.monotonic() < deadline, "the OPC UA port never opened"
                time.sleep(0.1)

    async def client(self, token: str | None = None, user: str | None = None,
                     secure: bool = True) -> Client:  # fmt: skip
        """A client of the server (not yet connected): the viewer's token by default."""
        c = Client(self.ua_url, timeout=10)
        c.application_uri = CLIENT_URI
        if secure:
            await c.set_security(SecurityPolicyBasic256Sha256, str(self.client_cert),
                                 str(self.client_key),
                                 mode=ua.MessageSecurityMode.SignAndEncrypt)  # fmt: skip
        token = self.viewer if token is None else token
        if token:
            c.set_user(token_id(token) if user is None else user)
            c.set_password(token)
        return c


def run_async(coro: Coroutine[Any, Any, T]) -> T:
    """``asyncio.run`` on a thread of its own: the browser tests' Playwright keeps an event
    loop running on this one for the whole session."""
    with ThreadPoolExecutor(1) as ex:
        return ex.submit(asyncio.run, coro).result()


def token_id(token: str) -> str:
    return token.split("_")[1]  # dcm_<id>_<secret>


@pytest.fixture(scope="module")
def plant(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Plant]:
    p = Plant(tmp_path_factory.mktemp("opcua")).start()
    try:
        yield p
    finally:
        p.server.close()


def create(plant: Plant, drive_id: str, name: str = "") -> None:
    r = plant.server.http.post("/api/v1/drives", json={"id": drive_id, "name": name})
    assert r.status_code == 201, r.text


def stream(plant: Plant, drive_id: str, seconds: float, first_seq: int = 0,
           start: float | None = None) -> list[dict[str, Any]]:  # fmt: skip
    """Batches of BATCH_S each, as a gateway sends them: each once its last interval has
    ended (never from the future). Returns every acknowledged estimate."""
    n = round(BATCH_S * 1000)
    start = time.time() - 1.0 if start is None else start
    estimates = []
    with httpx.Client(base_url=plant.server.url, headers=plant.server.headers,
                      timeout=30) as http:  # fmt: skip
        for k in range(round(seconds / BATCH_S)):
            seq = first_seq + k
            sl = slice(seq * n, (seq + 1) * n)
            t0 = start + seq * BATCH_S + 0.001
            wait = t0 + (n - 1) * 0.001 - time.time()
            if wait > 0:
                time.sleep(wait)
            r = http.post(f"/api/v1/drives/{drive_id}/samples",
                          json={"seq": seq, "t0": t0, "dt": 0.001, "va": RUN.va[sl].tolist(),
                                "ia": RUN.ia[sl].tolist()})  # fmt: skip
            assert r.status_code == 200, r.text
            estimates.append(r.json()["estimate"])
    return estimates


async def drive_node(c: Client, drive_id: str, quantity: str | None = None) -> Any:
    ns = await c.get_namespace_index(NAMESPACE_URI)
    path = [f"{ns}:Drives", f"{ns}:{drive_id}"] + ([f"{ns}:{quantity}"] if quantity else [])
    return await c.nodes.objects.get_child(path)


def seconds(dv: ua.DataValue) -> float:
    assert dv.SourceTimestamp is not None
    return dv.SourceTimestamp.replace(tzinfo=UTC).timestamp()


def test_each_drive_is_an_object_with_its_quantities_units_and_name(plant: Plant) -> None:
    create(plant, "mill1", "Mill 1, main drive")

    async def browse() -> None:
        async with await plant.client() as c:
            node = await wait_for_node(c, "mill1")
            assert (await node.read_display_name()).Text == "Mill 1, main drive"
            children = {(await ch.read_browse_name()).Name: ch for ch in await node.get_children()}
            assert set(children) == {q.name for q in QUANTITIES}
            for q in QUANTITIES:
                var = children[q.name]
                dv = await var.read_data_value(raise_on_bad_status=False)
                # No samples yet: a placeholder that says so.
                assert dv.StatusCode.value == ua.StatusCodes.BadWaitingForInitialData, q.name
                if q.unit is None:
                    continue
                eu = await (await var.get_child("0:EngineeringUnits")).read_value()
                assert (eu.DisplayName.Text, eu.UnitId) == (q.unit.symbol, q.unit.unit_id)
                assert eu.NamespaceUri == "http://www.opcfoundation.org/UA/units/un/cefact"
            assert (await children["temperature_c"].read_data_type()).Identifier == 11  # Double

    run_async(browse())


async def wait_for_node(c: Client, drive_id: str, timeout_s: float = 10.0) -> Any:
    """The drive's object, once the server has followed the fleet (within a sweep)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return await drive_node(c, drive_id)
        except UaStatusCodeError:
            assert time.monotonic() < deadline, f"{drive_id} never appeared"
            await asyncio.sleep(0.2)


def test_values_are_the_rest_estimates_stamped_with_their_samples_time(plant: Plant) -> None:
    create(plant, "mill2")
    stream(plant, "mill2", 2.0)
    rest = plant.server.http.get("/api/v1/drives/mill2/estimate").json()

    async def read() -> None:
        async with await plant.client() as c:
            await wait_for_node(c, "mill2")
            deadline = time.monotonic() + 10
            while True:  # the last batch's values, once written
                dvs = [await (await drive_node(c, "mill2", q.name)).read_data_value()
                       for q in QUANTITIES]  # fmt: skip
                if all(abs(seconds(dv) - rest["t"]) < 1e-6 for dv in dvs):
                    break
                assert time.monotonic() < deadline, [seconds(dv) for dv in dvs]
                await asyncio.sleep(0.1)
            assert [dv.Value.Value for dv in dvs] == values(rest)
            assert all(dv.StatusCode.is_good() for dv in dvs)
            assert rest["observable"] and rest["temperature_c"] > 0  # a real, running drive

    run_async(read())


def test_a_subscription_follows_a_streaming_gateway_and_stale_data_turns_bad(plant: Plant) -> None:
    create(plant, "mill3")
    got: list[tuple[float, float, float]] = []  # (source time s, temperature degC, arrived s)

    class Handler:
        def datachange_notification(self, node: Any, val: Any, data: Any) -> None:
            dv = data.monitored_item.Value
            if dv.StatusCode.is_good():
                got.append((seconds(dv), float(val), time.time()))

    async def run() -> tuple[list[dict[str, Any]], int]:
        async with await plant.client() as c:
            await wait_for_node(c, "mill3")
            node = await drive_node(c, "mill3", "temperature_c")
            sub = await c.create_subscription(50, Handler())
            await sub.subscribe_data_change(node)
            acks = await asyncio.to_thread(stream, plant, "mill3", 6.0)
            await asyncio.sleep(1.0)
            # The gateway has stopped: within the stale time (plus a sweep) the value is
            # bad, and as OPC UA has it, a bad value is none.
            deadline = time.monotonic() + STALE_S + 5
            while True:
                dv = await node.read_data_value(raise_on_bad_status=False)
                if dv.StatusCode.value == ua.StatusCodes.BadNoCommunication:
                    break
                assert time.monotonic() < deadline, dv.StatusCode
                await asyncio.sleep(0.2)
            assert dv.Value.Value is None and abs(seconds(dv) - acks[-1]["t"]) < 1e-6
            return acks, len(acks)

    acks, n = run_async(run())
    by_t = {a["t"]: a["temperature_c"] for a in acks}
    seen = {round(t, 6): v for t, v, _ in got}
    # Every update is an estimate the gateway was acknowledged, and most of the batches
    # reached the subscriber (the server coalesces within a publishing interval).
    assert all(any(abs(t - ta) < 1e-6 and v == va for ta, va in by_t.items())
               for t, v in seen.items())  # fmt: skip
    assert len(seen) >= 0.8 * n, (len(seen), n)
    assert abs(max(seen) - acks[-1]["t"]) < 1e-6  # the last one too
    lag = np.median([arrived - t for t, _, arrived in got])
    print(
        f"OPC UA: {len(seen)} of {n} batches as data changes, median lag from the last "
        f"sample to the client {1000 * lag:.0f} ms"
    )


def test_sessions_need_a_viewer_or_admin_token_as_user_and_password(plant: Plant) -> None:
    create(plant, "mill4")
    gateway = plant.server.token("gateway", "mill4")
    admin = plant.server.admin_token

    async def refused(**kw: Any) -> None:
        c = await plant.client(**kw)
        with pytest.raises((UaError, ConnectionError, TimeoutError, OSError)):
            await c.connect()
        await asyncio.sleep(0)
        try:
            await c.disconnect()
        except Exception:  # noqa: BLE001 (nothing to close after a refusal)
            pass

    async def run() -> None:
        await refused(token="")  # anonymous
        await refused(token=plant.viewer[:-2] + "xx")  # wrong password
        await refused(user="someone")  # a valid token under another user name
        await refused(token=gateway)  # gateways write samples; they do not read the plant
        await refused(secure=False)  # no None endpoint unless switched on ...
        # asyncua's server opens a None channel whatever the endpoints (discovery needs
        # one): a session on it, asked for anyway with good credentials, is refused.
        c = await plant.client(secure=False)
        await c.connect_socket()
        try:
            await c.send_hello()
            await c.open_secure_channel()
            with pytest.raises(UaError):  # the client sees no None endpoint: it complains
                await c.create_session()  # ... after the server made the session
            c.security_policy_uri = None
            with pytest.raises(UaStatusCodeError) as e:
                await c.activate_session(username=token_id(plant.viewer), password=plant.viewer)
            assert e.value.code == ua.StatusCodes.BadUserAccessDenied
            # Nor may anyone register a server with it (asyncua would, on any channel).
            with pytest.raises(UaStatusCodeError) as e:
                await c.uaclient.register_server(ua.RegisteredServer(
                    ServerUri="urn:dcmonitor:server", ProductUri="x", IsOnline=True))  # fmt: skip
            assert e.value.code == ua.StatusCodes.BadServiceUnsupported
        finally:
            c.disconnect_socket()
        async with await plant.client(token=admin) as c:  # an admin reads, as a viewer
            await wait_for_node(c, "mill4")
        async with await plant.client() as c:
            endpoints = await c.get_endpoints()
            assert {(e.SecurityPolicyUri.rsplit("#", 1)[1], e.SecurityMode) for e in endpoints} \
                == {("Basic256Sha256", ua.MessageSecurityMode.SignAndEncrypt)}  # fmt: skip
            assert all(t.TokenType == ua.UserTokenType.UserName
                       for e in endpoints for t in e.UserIdentityTokens)  # fmt: skip

    run_async(run())


def test_a_revoked_token_loses_its_open_session(plant: Plant) -> None:
    create(plant, "mill6")
    token = plant.server.token("viewer")

    async def run() -> None:
        async with await plant.client(token=token) as c:
            node = await drive_node(await _ready(c, "mill6"), "mill6", "temperature_c")
            await node.read_data_value(raise_on_bad_status=False)  # it reads
            revoke(plant, token_id(token))
            deadline = time.monotonic() + 10
            while True:
                try:
                    await node.read_data_value(raise_on_bad_status=False)
                except (UaError, ConnectionError, TimeoutError):
                    break  # the session is gone
                assert time.monotonic() < deadline, "still reading with a revoked token"
                await asyncio.sleep(0.2)
        # ... and it cannot come back.
        c = await plant.client(token=token)
        with pytest.raises(UaError):
            await c.connect()
        with contextlib.suppress(Exception):
            await c.disconnect()

    run_async(run())


def revoke(plant: Plant, tid: str) -> None:
    import subprocess
    import sys

    exe = Path(sys.executable).parent / "dcmonitor"
    subprocess.run([str(exe), "token", "revoke", tid], env=plant.server.env, check=True,
                   capture_output=True)  # fmt: skip


def test_writes_are_refused(plant: Plant) -> None:
    create(plant, "mill5")

    async def run() -> None:
        async with await plant.client() as c:
            node = await drive_node(await _ready(c, "mill5"), "mill5", "temperature_c")
            before = await node.read_data_value(raise_on_bad_status=False)
            with pytest.raises(UaStatusCodeError) as e:
                await node.write_value(ua.DataValue(ua.Variant(20.0, ua.VariantType.Double)))
            assert e.value.code == ua.StatusCodes.BadUserAccessDenied
            after = await node.read_data_value(raise_on_bad_status=False)
            assert after.Value == before.Value

    run_async(run())


async def _ready(c: Client, drive_id: str) -> Client:
    await wait_for_node(c, drive_id)
    return c


def test_objects_follow_drives_created_renamed_and_deleted(plant: Plant) -> None:
    create(plant, "crane1", "Crane 1")

    async def run() -> None:
        async with await plant.client() as c:
            node = await wait_for_node(c, "crane1")
            r = plant.server.http.patch("/api/v1/drives/crane1", json={"name": "Crane 1 hoist"})
            assert r.status_code == 200, r.text
            deadline = time.monotonic() + 10
            while (await node.read_display_name()).Text != "Crane 1 hoist":
                assert time.monotonic() < deadline, "not renamed"
                await asyncio.sleep(0.2)
            assert plant.server.http.delete("/api/v1/drives/crane1").status_code == 204
            deadline = time.monotonic() + 10
            while True:
                try:
                    await drive_node(c, "crane1")
                except UaStatusCodeError:
                    break
                assert time.monotonic() < deadline, "not removed"
                await asyncio.sleep(0.2)

    run_async(run())


def test_the_certificate_is_made_once_and_kept_across_restarts(plant: Plant) -> None:
    async def server_cert() -> bytes:
        async with await plant.client() as c:
            endpoints = await c.get_endpoints()
            return bytes(endpoints[0].ServerCertificate)

    first = run_async(server_cert())
    assert first == (plant.cert_dir / "server-cert.der").read_bytes()
    assert (plant.cert_dir / "server-key.pem").stat().st_mode & 0o077 == 0  # the key: private
    plant.server.stop()
    plant.start()
    assert run_async(server_cert()) == first


def test_a_sharded_service_serves_every_drive_from_its_first_process(tmp_path: Path) -> None:
    """On every core (DCMONITOR_WORKERS=2) the first process runs the OPC UA server; the
    drives the other process owns reach it over the live bus, like a browser's."""
    from dcmonitor.service.shards.mesh import shard_of

    ids = [next(d for d in (f"s{k}" for k in range(40)) if shard_of(d, 2) == i) for i in (0, 1)]
    p = Plant(tmp_path)
    p.server.env["DCMONITOR_WORKERS"] = "2"
    p.start()
    try:
        for d in ids:
            create(p, d)
        start = time.time() - 1.0
        for d in ids:
            stream(p, d, 1.0, start=start)
        rest = {d: p.server.http.get(f"/api/v1/drives/{d}/estimate").json() for d in ids}

        async def read() -> None:
            async with await p.client() as c:
                for d in ids:
                    await wait_for_node(c, d)
                    deadline = time.monotonic() + 10
                    while True:
                        dvs = [await (await drive_node(c, d, q.name)).read_data_value(
                            raise_on_bad_status=False) for q in QUANTITIES]  # fmt: skip
                        times = [seconds(dv) if dv.SourceTimestamp else 0.0 for dv in dvs]
                        if all(abs(t - rest[d]["t"]) < 1e-6 for t in times):
                            break
                        assert time.monotonic() < deadline, d
                        await asyncio.sleep(0.1)
                    assert [dv.Value.Value for dv in dvs] == values(rest[d]), d

        run_async(read())
    finally:
        p.server.close()


@pytest.mark.parametrize("url", ["http://0.0.0.0:4840", "opc.tcp://0.0.0.0/dcmonitor",
                                 "opc.tcp://0.0.0.0:99999/x"])  # fmt: skip
def test_a_bad_opcua_url_stops_the_service_naming_the_setting(tmp_path: Path, url: str) -> None:
    import subprocess
    import sys

    exe = Path(sys.executable).parent / "dcmonitor"
    env = os.environ | {"DCMONITOR_DATABASE_URL": f"sqlite:///{tmp_path / 'x.db'}",
                        "DCMONITOR_PORT": str(free_port()), "DCMONITOR_OPCUA_URL": url}  # fmt: skip
    out = subprocess.run([str(exe), "serve"], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode != 0
    assert "opcua_url" in out.stderr, out.stderr
