"""Alarms: list (active or all) and acknowledge (who and when are stored)."""

from __future__ import annotations

import time
from dataclasses import asdict
from typing import Annotated, Any

import anyio.to_thread
from fastapi import APIRouter, HTTPException, Path, Query
from pydantic import BaseModel, ConfigDict, Field

from dcmonitor.service.deps import PrincipalDep, StoreDep

router = APIRouter(prefix="/api/v1/alarms", tags=["alarms"])


class Ack(BaseModel):
    model_config = ConfigDict(extra="forbid")
    by: str = Field(min_length=1, max_length=200, description="who acknowledges")


@router.get("")
def list_alarms(
    p: PrincipalDep,
    store: StoreDep,
    active: Annotated[bool | None, Query(description="true: active only; false: cleared")] = None,
    drive_id: Annotated[str | None, Query()] = None,
) -> list[dict[str, Any]]:
    if p.role == "gateway":  # its own drives' alarms only
        p.require_read(drive_id)
    return [asdict(a) | {"active": a.cleared_at is None} for a in store.alarms(active, drive_id)]


@router.post("/{alarm_id}/ack")
async def ack_alarm(
    p: PrincipalDep, alarm_id: Annotated[int, Path(ge=1, lt=2**63)], body: Ack, store: StoreDep
) -> dict[str, Any]:
    p.require_role("admin", "viewer")
    rec = await anyio.to_thread.run_sync(store.ack_alarm, alarm_id, body.by, time.time())
    if rec is None:
        raise HTTPException(404, f"alarm {alarm_id} not found")
    return asdict(rec) | {"active": rec.cleared_at is None}
