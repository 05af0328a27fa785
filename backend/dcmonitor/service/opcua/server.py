"""The OPC UA server (asyncua) beside the REST API, on the service's event loop.

Address space: ``Objects/Drives/<drive id>/<quantity>`` (browse names), NodeIds
``ns=<urn:dcmonitor:drives>;s=drives/<id>/<quantity>``: an object per drive, added,
renamed (its DisplayName is the drive's name) and removed as the drives are, with
the :data:`~dcmonitor.service.opcua.variables.QUANTITIES` as variables. Each
analog variable is an AnalogUnitType with its EngineeringUnits. Every value
carries the source timestamp of the samples its estimate came from (the batch's
last sample, epoch s) and a status: Good, BadWaitingForInitialData before a
drive's first estimate, BadNoCommunication once its newest estimate came more than
``stale_s`` ago (no current data; OPC UA sends no value with a bad status, so a PLC
cannot act on a temperature the service no longer knows).

Values follow the live bus as a browser does (a subscriber to every drive,
coalesced): a batch applied is an OPC UA data change at the next publishing
interval of each client's subscription, and ingest never waits on a client.

Security, by default: the only endpoint is Basic256Sha256 Sign & Encrypt, with a
self-signed application certificate the service generates once under
``cert_dir`` and keeps (renewed when it expires); ``insecure`` adds a None
endpoint. Sessions authenticate with a user name and password: the user name is
a dcmonitor token's id, the password the token itself; admin and viewer tokens
are admitted, as viewers. Anonymous sessions, gateway tokens and wrong
credentials are refused, and so is every write and method call.
"""

from __future__ import annotations

import asyncio
import logging
import os
import socket
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import anyio.to_thread
from asyncua import ua
from asyncua.common.node import Node
from asyncua.common.utils import ServiceError
from asyncua.crypto import cert_gen
from asyncua.crypto.cert_gen import setup_self_signed_certificate
from asyncua.crypto.permission_rules import USER_TYPES, SimpleRoleRuleset, User, UserRole
from asyncua.server.server import Server
from asyncua.server.user_managers import UserManager
from asyncua.ua.attribute_ids import AttributeIds
from asyncua.ua.object_ids import ObjectIds
from asyncua.ua.status_codes import StatusCodes
from cryptography import x509
from cryptography.hazmat.primitives import hashes
from cryptography.x509.oid import ExtendedKeyUsageOID

from dcmonitor.service.auth import Authenticator, AuthError
from dcmonitor.service.fleet import Fleet
from dcmonitor.service.opcua.variables import NAMESPACE_URI, QUANTITIES, UNECE_URI, Quantity, values

log = logging.getLogger("dcmonitor.opcua")

APPLICATION_URI = "urn:dcmonitor:server"
#: How often drives are reconciled with the fleet and ages checked, s.
SWEEP_S = 1.0
#: Estimates arriving within this long are written together, s.
COALESCE_S = 0.02

_VARIANT = {"double": ua.VariantType.Double, "int32": ua.VariantType.Int32,
            "boolean": ua.VariantType.Boolean}  # fmt: skip
_DATATYPE = {"double": ObjectIds.Double, "int32": ObjectIds.Int32,
             "boolean": ObjectIds.Boolean}  # fmt: skip
_INITIAL = {"double": 0.0, "int32": 0, "boolean": False}
_GOOD = ua.StatusCode(StatusCodes.Good)
_WAITING = ua.StatusCode(StatusCodes.BadWaitingForInitialData)
_STALE = ua.StatusCode(StatusCodes.BadNoCommunication)


def thumbprint(der: bytes) -> str:
    """A certificate's SHA-1 thumbprint (hex, colons): what an OPC UA client shows when it
    asks whether to trust the server."""
    return x509.load_der_x509_certificate(der).fingerprint(hashes.SHA1()).hex(":")


def describe(url: str, cert_dir: Path, insecure: bool, stale_s: float) -> dict[str, Any]:
    """How a client connects (``GET /api/v1/plant``), from the settings and the kept
    certificate: the same answer from every process of a sharded service."""
    cert = cert_dir / "server-cert.der"
    u = urlsplit(url)
    if u.hostname in ("0.0.0.0", "::"):  # every interface: the name the certificate has
        url = u._replace(netloc=f"{socket.gethostname()}:{u.port}").geturl()
    return {"url": url, "namespace_uri": NAMESPACE_URI,
            "security": ["Basic256Sha256 SignAndEncrypt"] + (["None"] if insecure else []),
            "certificate_sha1": thumbprint(cert.read_bytes()) if cert.is_file() else None,
            "stale_s": stale_s, "browse_path": "Objects/Drives/<drive id>/<quantity>",
            "user": "a viewer or admin token's id; password: the token"}  # fmt: skip


def _refuse_registration(*_: Any, **__: Any) -> None:
    raise ServiceError(StatusCodes.BadServiceUnsupported)  # a service fault to the client


class TokenUsers(UserManager):
    """User name = a token's id, password = the token: admin and viewer tokens read.

    ``secure_only``: refuse a session on a channel without security. asyncua accepts a
    None channel whatever the endpoints offer (discovery needs one), and activates a
    session on it; the channel's peer certificate, which asyncua passes here, is empty
    only on such a channel."""

    def __init__(self, auth: Authenticator, secure_only: bool = True) -> None:
        self.auth, self.secure_only = auth, secure_only

    def get_user(self, iserver: Any, username: str | None = None, password: str | None = None,
                 certificate: Any = None) -> User | None:  # fmt: skip
        if not username or not password:
            return None
        if self.secure_only and not certificate:
            log.warning("OPC UA session refused: user %s on a channel without security "
                        "(opcua_insecure is off)", username)  # fmt: skip
            return None
        try:
            p = self.auth.authenticate(password)
        except AuthError:
            log.warning("OPC UA session refused: user %s, unknown or revoked token", username)
            return None
        if p.token_id != username or p.role not in ("admin", "viewer"):
            log.warning("OPC UA session refused: user %s (a %s token%s)", username, p.role,
                        "" if p.token_id == username else " of another id")  # fmt: skip
            return None
        return User(role=UserRole.User, name=p.token_id)


class ReadOnly(SimpleRoleRuleset):
    """What a session may ask: browse, read and subscribe; never write or call."""

    _REFUSED = {ObjectIds.WriteRequest_Encoding_DefaultBinary,
                ObjectIds.CallRequest_Encoding_DefaultBinary}  # fmt: skip

    def __init__(self) -> None:
        self._allowed = {ua.NodeId(t) for t in USER_TYPES if t not in self._REFUSED}

    def check_validity(self, user: User, action_type_id: ua.NodeId, body: Any) -> bool:
        return user.role == UserRole.User and action_type_id in self._allowed


@dataclass
class _Drive:
    name: str
    t: float | None = None  # the newest estimate's time, epoch s
    received: float = 0.0  # when it came, by this server's clock (epoch s)
    stale: bool = False
    values: list[Any] | None = None


class OpcUaServer:
    """``url``: ``opc.tcp://HOST:PORT/PATH`` to listen on; ``cert_dir``: where the
    application certificate and its key are kept."""

    def __init__(self, url: str, cert_dir: Path, fleet: Fleet, auth: Authenticator,
                 insecure: bool = False, stale_s: float = 10.0) -> None:  # fmt: skip
        self.url, self.cert_dir, self.fleet = url, cert_dir, fleet
        self.insecure, self.stale_s = insecure, stale_s
        self._auth = auth
        self._server = Server(user_manager=TokenUsers(auth, secure_only=not insecure))
        self._drives: dict[str, _Drive] = {}
        self._ns = 0
        self._folder: Node | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._sub = fleet.live.subscribe(None)

    async def start(self) -> None:
        s = self._server
        await s.init()
        s.set_endpoint(self.url)
        s.set_server_name("dcmonitor")
        await s.set_application_uri(APPLICATION_URI)
        await self._certificate()
        policies = [ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt]
        if self.insecure:
            policies.append(ua.SecurityPolicyType.NoSecurity)
        s.set_security_policy(policies, permission_ruleset=ReadOnly())
        s.set_identity_tokens([ua.UserNameIdentityToken])
        # RegisterServer(2) is answered by asyncua on any channel, before any session or
        # rule: nobody registers servers here.
        s.iserver.register_server = _refuse_registration  # type: ignore[method-assign]
        s.iserver.register_server2 = _refuse_registration  # type: ignore[method-assign]
        self._ns = await s.register_namespace(NAMESPACE_URI)
        folder = ua.NodeId("drives", self._ns)
        self._folder = await s.nodes.objects.add_folder(
            folder, ua.QualifiedName("Drives", self._ns)
        )
        await self.sync_drives()
        try:
            await s.start()
        except OSError as e:
            raise OSError(f"opcua_url: cannot listen on {self.url}: {e}") from e
        self._tasks = [asyncio.create_task(self._follow()), asyncio.create_task(self._sweep())]
        log.info("OPC UA on %s (%s), %d drives", self.url,
                 "Basic256Sha256 Sign & Encrypt" + (" and None" if self.insecure else ""),
                 len(self._drives))  # fmt: skip

    async def stop(self) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            try:
                await t
            except asyncio.CancelledError:
                pass
        self.fleet.live.unsubscribe(self._sub)
        await self._server.stop()

    async def _certificate(self) -> None:
        """The application certificate under ``cert_dir``: made once, kept, renewed when
        it is no longer valid (expired, or another host name)."""
        self.cert_dir.mkdir(parents=True, exist_ok=True)
        key, cert = self.cert_dir / "server-key.pem", self.cert_dir / "server-cert.der"
        if not key.is_file():  # made here, private from its first byte
            pem = cert_gen.dump_private_key_as_pem(cert_gen.generate_private_key())
            fd = os.open(key, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            with os.fdopen(fd, "wb") as f:
                f.write(pem)
        await setup_self_signed_certificate(key, cert, APPLICATION_URI, socket.gethostname(),
                                            [ExtendedKeyUsageOID.SERVER_AUTH],
                                            {"commonName": "dcmonitor",
                                             "organizationName": "dcmonitor"})  # fmt: skip
        key.chmod(0o600)
        await self._server.load_certificate(str(cert))
        await self._server.load_private_key(str(key))
        log.info("OPC UA application certificate %s, SHA-1 thumbprint %s", cert,
                 thumbprint(cert.read_bytes()))  # fmt: skip

    # -- the drives ---------------------------------------------------------------------

    def _id(self, drive_id: str, name: str | None = None) -> ua.NodeId:
        return ua.NodeId(f"drives/{drive_id}" + (f"/{name}" if name else ""), self._ns)

    async def sync_drives(self) -> None:
        """Follow the fleet: new drives get an object, deleted ones lose theirs, a renamed
        one its DisplayName."""
        wanted: dict[str, str] = {}
        for drive_id in self.fleet.ids():
            try:
                wanted[drive_id] = self.fleet.runtime(drive_id).config.name or drive_id
            except LookupError:  # deleted meanwhile
                continue
        for drive_id in [d for d in self._drives if d not in wanted]:
            del self._drives[drive_id]
            await self._server.delete_nodes([self._server.get_node(self._id(drive_id))],
                                            recursive=True)  # fmt: skip
        for drive_id, name in wanted.items():
            known = self._drives.get(drive_id)
            if known is None:
                await self._add(drive_id, name)
            elif known.name != name:
                known.name = name
                await self._server.write_attribute_value(
                    self._id(drive_id), ua.DataValue(ua.Variant(ua.LocalizedText(name))),
                    AttributeIds.DisplayName)  # fmt: skip

    async def _add(self, drive_id: str, name: str) -> None:
        assert self._folder is not None
        obj = ua.AddNodesItem()
        obj.RequestedNewNodeId = self._id(drive_id)
        obj.BrowseName = ua.QualifiedName(drive_id, self._ns)
        obj.NodeClass, obj.ParentNodeId = ua.NodeClass.Object, self._folder.nodeid
        obj.ReferenceTypeId = ua.NodeId(ObjectIds.Organizes)
        obj.TypeDefinition = ua.NodeId(ObjectIds.BaseObjectType)
        attrs = ua.ObjectAttributes()
        attrs.DisplayName, attrs.Description = ua.LocalizedText(name), ua.LocalizedText(
            f"drive {drive_id}")  # fmt: skip
        obj.NodeAttributes = attrs
        items = [obj]
        for q in QUANTITIES:
            items += self._variable(drive_id, q)
        results = await self._server.iserver.isession.add_nodes(items)
        for r in results:
            r.StatusCode.check()
        self._drives[drive_id] = _Drive(name)
        try:
            est = self.fleet.estimate(drive_id)
        except LookupError:
            est = None
        if est is not None:
            await self._write(drive_id, est.model_dump(), received=est.t)
            return
        for q in QUANTITIES:  # no data yet: a placeholder, marked as such
            await self._server.write_attribute_value(self._id(drive_id, q.name), ua.DataValue(
                ua.Variant(_INITIAL[q.kind], _VARIANT[q.kind]), StatusCode=_WAITING,
                ServerTimestamp=datetime.now(UTC)))  # fmt: skip

    def _variable(self, drive_id: str, q: Quantity) -> list[ua.AddNodesItem]:
        var = ua.AddNodesItem()
        var.RequestedNewNodeId = self._id(drive_id, q.name)
        var.BrowseName = ua.QualifiedName(q.name, self._ns)
        var.NodeClass, var.ParentNodeId = ua.NodeClass.Variable, self._id(drive_id)
        var.ReferenceTypeId = ua.NodeId(ObjectIds.HasComponent)
        var.TypeDefinition = ua.NodeId(ObjectIds.AnalogUnitType if q.unit is not None
                                       else ObjectIds.BaseDataVariableType)  # fmt: skip
        attrs = ua.VariableAttributes()
        attrs.DisplayName, attrs.Description = ua.LocalizedText(q.name), ua.LocalizedText(
            q.description)  # fmt: skip
        attrs.DataType = ua.NodeId(_DATATYPE[q.kind])
        attrs.Value = ua.Variant(_INITIAL[q.kind], _VARIANT[q.kind])
        attrs.ValueRank = ua.ValueRank.Scalar
        attrs.AccessLevel = attrs.UserAccessLevel = ua.AccessLevel.CurrentRead.mask
        attrs.WriteMask = attrs.UserWriteMask = 0
        var.NodeAttributes = attrs
        if q.unit is None:
            return [var]
        eu = ua.AddNodesItem()
        eu.RequestedNewNodeId = self._id(drive_id, f"{q.name}/EngineeringUnits")
        eu.BrowseName = ua.QualifiedName("EngineeringUnits", 0)
        eu.NodeClass, eu.ParentNodeId = ua.NodeClass.Variable, var.RequestedNewNodeId
        eu.ReferenceTypeId = ua.NodeId(ObjectIds.HasProperty)
        eu.TypeDefinition = ua.NodeId(ObjectIds.PropertyType)
        info = ua.EUInformation(NamespaceUri=UNECE_URI, UnitId=q.unit.unit_id,
                                DisplayName=ua.LocalizedText(q.unit.symbol),
                                Description=ua.LocalizedText(q.unit.name))  # fmt: skip
        pattrs = ua.VariableAttributes()
        pattrs.DisplayName = ua.LocalizedText("EngineeringUnits")
        pattrs.DataType = ua.NodeId(ObjectIds.EUInformation)
        pattrs.Value = ua.Variant(info, ua.VariantType.ExtensionObject)
        pattrs.ValueRank = ua.ValueRank.Scalar
        pattrs.AccessLevel = pattrs.UserAccessLevel = ua.AccessLevel.CurrentRead.mask
        eu.NodeAttributes = pattrs
        return [var, eu]

    # -- the values ---------------------------------------------------------------------

    async def _write(self, drive_id: str, est: dict[str, Any],
                     received: float | None = None) -> None:  # fmt: skip
        """The drive's variables from ``est``, stamped with its time; Good unless it came
        (``received``, epoch s; None: now) more than ``stale_s`` ago."""
        d = self._drives[drive_id]
        d.t, d.values = float(est["t"]), values(est)
        # Current data is data that came lately, whatever the gateway's clock says; an
        # estimate restored at the start (no arrival) counts from its own time.
        d.received = time.time() if received is None else received
        d.stale = time.time() - d.received > self.stale_s
        await self._write_values(drive_id, d)

    async def _write_values(self, drive_id: str, d: _Drive) -> None:
        assert d.t is not None and d.values is not None
        source = datetime.fromtimestamp(d.t, UTC)
        server = datetime.now(UTC)
        status = _STALE if d.stale else _GOOD
        for q, v in zip(QUANTITIES, d.values, strict=True):
            await self._server.write_attribute_value(self._id(drive_id, q.name), ua.DataValue(
                ua.Variant(v, _VARIANT[q.kind]), StatusCode=status, SourceTimestamp=source,
                ServerTimestamp=server))  # fmt: skip

    async def _follow(self) -> None:
        """Every estimate the live bus carries becomes the drive's values."""
        sub = self._sub
        while True:
            await sub.ready.wait()
            await asyncio.sleep(COALESCE_S)
            try:
                await self._apply(sub.take()["estimates"])
            except Exception:  # noqa: BLE001 (logged; the next estimates are written)
                log.exception("OPC UA: writing estimates failed")

    async def _apply(self, pending: list[dict[str, Any]]) -> None:
        """Estimates from the live bus become the drives' values."""
        unknown = False
        for est in pending:
            if est["drive_id"] in self._drives:
                await self._write(est["drive_id"], est)
            else:
                unknown = True
        if unknown:  # a drive created a moment ago: its object first, then its values
            await self.sync_drives()
            for est in pending:
                if est["drive_id"] in self._drives:
                    await self._write(est["drive_id"], est)

    async def _close_revoked(self) -> None:
        """A session whose token was revoked is closed (within a sweep), as the REST API
        and the WebSockets refuse it within a second."""
        sessions = [x for x in getattr(self._server.iserver, "_external_sessions", {}).values()
                    if x.user is not None and x.user.name]  # fmt: skip
        if not sessions:
            return
        tokens = await anyio.to_thread.run_sync(self._auth.store.list_tokens)
        revoked = {t.id for t in tokens if t.revoked_at is not None}
        for x in sessions:
            if x.user.name in revoked:
                log.warning("OPC UA session of token %s closed: the token was revoked",
                            x.user.name)  # fmt: skip
                await x.close_session()

    async def _sweep(self) -> None:
        """Every ``SWEEP_S``: the drives follow the fleet, and a drive whose newest data is
        older than ``stale_s`` turns BadNoCommunication; sessions of revoked tokens close."""
        while True:
            await asyncio.sleep(SWEEP_S)
            try:
                await self.sync_drives()
                await self._close_revoked()
                now = time.time()
                for drive_id, d in list(self._drives.items()):
                    if d.t is not None and not d.stale and now - d.received > self.stale_s:
                        d.stale = True
                        await self._write_values(drive_id, d)
            except Exception:  # noqa: BLE001 (logged; the next sweep tries again)
                log.exception("OPC UA: sweep failed")
