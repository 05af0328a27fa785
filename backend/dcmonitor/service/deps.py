"""FastAPI dependencies as Annotated aliases; a missing drive is a 404 here, once.

All `async def`: they only look things up, and FastAPI runs a plain `def`
dependency on a worker thread (a thread hop per dependency per request).
"""

from __future__ import annotations

from typing import Annotated
from urllib.parse import urlsplit

from fastapi import Depends, Query, Request, WebSocket
from fastapi.dependencies.models import Dependant
from fastapi.exceptions import RequestValidationError
from fastapi.routing import APIRoute
from starlette.requests import HTTPConnection

from dcmonitor.service.auth import (
    AuthError,
    Principal,
    RateLimited,
    admit,
    bearer,
)
from dcmonitor.service.fleet import Fleet
from dcmonitor.service.runtime import DriveRuntime
from dcmonitor.service.settings import Settings
from dcmonitor.service.store import Store


async def get_fleet(request: Request) -> Fleet:
    fleet: Fleet = request.app.state.fleet
    return fleet


async def get_store(request: Request) -> Store:
    store: Store = request.app.state.store
    return store


async def get_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


FleetDep = Annotated[Fleet, Depends(get_fleet)]
#: The recent duty a forecast repeats, s (10 to 60 min; at least 1 min).
ForecastWindowS = Annotated[float, Query(ge=60, le=3600, description="the recent duty to "
                                         "repeat, s (10 to 60 min)")]  # fmt: skip
StoreDep = Annotated[Store, Depends(get_store)]
SettingsDep = Annotated[Settings, Depends(get_settings)]


def principal_of(conn: HTTPConnection, token: str | None) -> Principal:
    """Authenticate ``token`` (None: none given) and charge its rate limit."""
    state = conn.app.state
    return admit(state.auth, state.limiter, token, conn.client.host if conn.client else None)


async def get_principal(request: Request) -> Principal:
    return principal_of(request, bearer(request.headers.get("authorization")))


PrincipalDep = Annotated[Principal, Depends(get_principal)]


async def get_admin(p: PrincipalDep) -> Principal:
    p.require_role("admin")
    return p


AdminDep = Annotated[Principal, Depends(get_admin)]


# The token is checked before the drive is looked up: without the right, an unknown drive
# is a 401/403 like a known one (no probing for ids).
async def get_readable_drive(drive_id: str, p: PrincipalDep, fleet: FleetDep) -> DriveRuntime:
    p.require_read(drive_id)
    return fleet.runtime(drive_id)


async def get_writable_drive(drive_id: str, p: PrincipalDep, fleet: FleetDep) -> DriveRuntime:
    try:
        p.require_samples(drive_id)
    except AuthError:
        fleet.count_rejected("forbidden")
        raise
    return fleet.runtime(drive_id)


async def get_configurable_drive(drive_id: str, p: AdminDep, fleet: FleetDep) -> DriveRuntime:
    return fleet.runtime(drive_id)


ReadableDriveDep = Annotated[DriveRuntime, Depends(get_readable_drive)]
WritableDriveDep = Annotated[DriveRuntime, Depends(get_writable_drive)]
ConfigurableDriveDep = Annotated[DriveRuntime, Depends(get_configurable_drive)]


def _query_names(dep: Dependant) -> set[str]:
    """The query parameters of a route's dependency tree, by their wire names."""
    names = {p.alias for p in dep.query_params}
    for sub in dep.dependencies:
        names |= _query_names(sub)
    return names


async def refuse_unknown_query(conn: HTTPConnection) -> None:
    """A query parameter the route does not take is a 422 naming it, not silently ignored
    (``?max_point=10`` would otherwise return 1000 points as if asked for)."""
    route = conn.scope.get("route")
    if conn.scope["type"] != "http" or not isinstance(route, APIRoute):
        return
    allowed: frozenset[str] | None = getattr(route, "_dcmonitor_query", None)
    if allowed is None:  # worked out once per route, kept on the route itself
        allowed = frozenset(_query_names(route.dependant))
        route._dcmonitor_query = allowed  # type: ignore[attr-defined]
    unknown = sorted(set(conn.query_params) - allowed)
    if unknown:
        hint = ", ".join(sorted(allowed)) or "none"
        raise RequestValidationError([
            {"loc": ("query", name), "msg": f"unknown query parameter (this route takes: {hint})",
             "type": "extra_forbidden"}
            for name in unknown
        ])  # fmt: skip


#: WebSocket close codes (application range; the last three digits read as HTTP statuses).
CLOSE_UNAUTHORIZED, CLOSE_FORBIDDEN, CLOSE_RATE_LIMITED = 4401, 4403, 4429


def origin_allowed(ws: WebSocket) -> bool:
    """A browser's Origin must be the service's own or a configured one (no cross-site
    WebSocket hijacking with a viewer's stored token); clients without one are not browsers."""
    origin = ws.headers.get("origin")
    if origin is None:
        return True
    allowed: list[str] = ws.app.state.settings.allowed_origins
    if origin in allowed:
        return True
    host = ws.headers.get("host", "")
    return urlsplit(origin).netloc == host and host != ""


#: The WebSocket subprotocol that carries a browser's token: ``[BEARER_PROTOCOL, token]``
#: (browsers cannot set headers on a WebSocket, and a token in the URL ends up in logs).
BEARER_PROTOCOL = "dcmonitor.bearer"


def ws_token(ws: WebSocket) -> tuple[str | None, str | None]:
    """(token, subprotocol to accept) of a WebSocket: ``Authorization: Bearer`` (gateways)
    or the ``dcmonitor.bearer`` subprotocol followed by the token (browsers)."""
    offered = [p.strip() for p in ws.headers.get("sec-websocket-protocol", "").split(",")]
    if len(offered) >= 2 and offered[0] == BEARER_PROTOCOL and offered[1]:
        return offered[1], BEARER_PROTOCOL
    return bearer(ws.headers.get("authorization")), None


async def ws_principal(ws: WebSocket) -> tuple[Principal, str | None] | None:
    """Check a WebSocket's Origin and token, and accept it; (principal, subprotocol), or
    None when it was refused or closed."""
    if not origin_allowed(ws):
        await ws.close(code=1008)  # before accept: the handshake gets HTTP 403
        return None
    subprotocol = None
    try:
        token, subprotocol = ws_token(ws)
        p = principal_of(ws, token)
    except (AuthError, RateLimited) as e:
        await ws.accept(subprotocol=subprotocol)
        await ws_refuse(ws, e)
        return None
    await ws.accept(subprotocol=subprotocol)
    return p, subprotocol


def ws_recheck(ws: WebSocket) -> Principal:
    """The token again, for each message of an open socket: a revocation and the rate
    limit apply to it as to HTTP (the 1 s cache keeps it cheap). Raises as ``principal_of``."""
    token, _ = ws_token(ws)
    return principal_of(ws, token)


async def ws_refuse(ws: WebSocket, e: AuthError | RateLimited) -> None:
    """Answer and close an accepted socket: no valid token (4401), no right (4403), or
    over its rate (4429)."""
    status = e.status if isinstance(e, AuthError) else 429
    codes = {401: CLOSE_UNAUTHORIZED, 403: CLOSE_FORBIDDEN}
    await ws.send_json({"error": str(e), "status": status})
    await ws.close(code=codes.get(status, CLOSE_RATE_LIMITED))
