"""Drives: create, list, read, reconfigure, delete."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Response, status
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError

from dcmonitor.service import calibration_status
from dcmonitor.service.deps import (
    AdminDep,
    ConfigurableDriveDep,
    FleetDep,
    PrincipalDep,
    ReadableDriveDep,
    StoreDep,
)
from dcmonitor.service.refusals import DriveNotFound
from dcmonitor.service.schemas import Drive, DriveConfig, DriveCreate, DrivePatch, field_errors
from dcmonitor.service.store import DriveRecord

router = APIRouter(prefix="/api/v1/drives", tags=["drives"])


def drive_out(rec: DriveRecord) -> Drive:
    return Drive(id=rec.id, created_at=rec.created_at, updated_at=rec.updated_at, **rec.config)


@router.post("", status_code=status.HTTP_201_CREATED)
async def create_drive(_: AdminDep, body: DriveCreate, fleet: FleetDep) -> Drive:
    config = DriveConfig.model_validate(body.model_dump(exclude={"id"}))
    return drive_out(await fleet.create(body.id, config))


@router.get("")
def list_drives(p: PrincipalDep, store: StoreDep) -> list[Drive]:
    """Every drive (a gateway token: its own drives)."""
    return [drive_out(r) for r in store.list_drives() if p.can_read(r.id)]


@router.get("/{drive_id}")
def get_drive(drive: ReadableDriveDep, store: StoreDep) -> Drive:
    rec = store.get_drive(drive.drive_id)
    if rec is None:
        raise DriveNotFound(drive.drive_id)
    return drive_out(rec)


@router.get("/{drive_id}/calibration")
def get_calibration(drive: ReadableDriveDep, store: StoreDep) -> dict[str, Any]:
    """Where the drive's cold-resistance calibration stands: ``state`` (``calibrated``,
    ``armed``: the next 300 s of running calibrate, or ``not_calibrated``), ``reason`` in
    words (``not calibrated — motor may have been warm: …`` until there is evidence of a
    cold motor), ``t`` (epoch s) of the event that decided it, and when calibrated the
    ``factor`` applied (1) and the Ra0's ``ra0_relative_sd`` (1)."""
    rec = store.get_drive(drive.drive_id)
    if rec is None:
        raise DriveNotFound(drive.drive_id)
    config = DriveConfig.model_validate(rec.config)
    events = store.events_of_kinds(drive.drive_id, calibration_status.KINDS)
    st = calibration_status.status(config.cold_at_creation, config.motor, events)
    return {"drive_id": drive.drive_id, "state": st.state, "reason": st.reason, "t": st.t,
            "factor": st.factor, "ra0_relative_sd": st.ra0_relative_sd}  # fmt: skip


@router.patch("/{drive_id}")
async def patch_drive(drive: ConfigurableDriveDep, body: DrivePatch, fleet: FleetDep) -> Drive:
    """Replace the sections given; the result is validated whole (422 naming the field)."""
    try:
        rec = await fleet.reconfigure(drive.drive_id, body.model_dump(exclude_none=True))
    except ValidationError as e:
        raise RequestValidationError(field_errors(e, ("body",))) from None
    return drive_out(rec)


@router.post("/{drive_id}/cold", status_code=status.HTTP_202_ACCEPTED)
async def declare_cold(drive: ConfigurableDriveDep, fleet: FleetDep) -> dict[str, str]:
    """The motor is at ambient now (an admin's word): its next 300 s of running calibrate
    the cold resistance Ra0. The declaration is a ``cold_declared`` event, and the outcome
    another (``calibration`` with its factor and uncertainty, or ``calibration_refused``
    for a reading no cold winding of the motor gives, never applied) in
    ``/drives/{id}/events``; ``/drives/{id}/calibration`` says where it stands."""
    await fleet.declare_cold(drive.drive_id)
    return {"drive_id": drive.drive_id, "calibration": "armed"}


@router.delete("/{drive_id}", status_code=status.HTTP_204_NO_CONTENT)
async def delete_drive(drive: ConfigurableDriveDep, fleet: FleetDep) -> Response:
    await fleet.delete(drive.drive_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)
