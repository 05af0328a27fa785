"""FastAPI dependencies as Annotated aliases; a missing drive is a 404 here, once.

All `async def`: they only look things up, and FastAPI runs a plain `def`
dependency on a worker thread (a thread hop per dependency per request).
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request
from fastapi.dependencies.models import Dependant
from fastapi.exceptions import RequestValidationError
from fastapi.routing import APIRoute
from starlette.requests import HTTPConnection

from dcmonitor.service.fleet import DriveRuntime, Fleet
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
StoreDep = Annotated[Store, Depends(get_store)]
SettingsDep = Annotated[Settings, Depends(get_settings)]


async def get_drive(drive_id: str, fleet: FleetDep) -> DriveRuntime:
    return fleet.runtime(drive_id)  # DriveNotFound -> 404 in the app's handler


DriveDep = Annotated[DriveRuntime, Depends(get_drive)]


_ALLOWED_QUERY: dict[int, frozenset[str]] = {}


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
    allowed = _ALLOWED_QUERY.get(id(route))
    if allowed is None:
        allowed = _ALLOWED_QUERY[id(route)] = frozenset(_query_names(route.dependant))
    unknown = sorted(set(conn.query_params) - allowed)
    if unknown:
        hint = ", ".join(sorted(allowed)) or "none"
        raise RequestValidationError([
            {"loc": ("query", name), "msg": f"unknown query parameter (this route takes: {hint})",
             "type": "extra_forbidden"}
            for name in unknown
        ])  # fmt: skip
