"""FastAPI dependencies as Annotated aliases; a missing drive is a 404 here, once."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from dcmonitor.service.fleet import DriveRuntime, Fleet
from dcmonitor.service.settings import Settings
from dcmonitor.service.store import Store


def get_fleet(request: Request) -> Fleet:
    fleet: Fleet = request.app.state.fleet
    return fleet


def get_store(request: Request) -> Store:
    store: Store = request.app.state.store
    return store


def get_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


FleetDep = Annotated[Fleet, Depends(get_fleet)]
StoreDep = Annotated[Store, Depends(get_store)]
SettingsDep = Annotated[Settings, Depends(get_settings)]


def get_drive(drive_id: str, fleet: FleetDep) -> DriveRuntime:
    return fleet.runtime(drive_id)  # DriveNotFound -> 404 in the app's handler


DriveDep = Annotated[DriveRuntime, Depends(get_drive)]
