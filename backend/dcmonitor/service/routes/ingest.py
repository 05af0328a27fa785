"""Sample ingest over HTTP: one drive's batch, or batches of several drives."""

from __future__ import annotations

from fastapi import APIRouter

from dcmonitor.service.deps import DriveDep, FleetDep
from dcmonitor.service.schemas import DriveBatch, IngestAck, SampleBatch

router = APIRouter(prefix="/api/v1", tags=["ingest"])


@router.post("/drives/{drive_id}/samples")
async def post_samples(body: SampleBatch, drive: DriveDep, fleet: FleetDep) -> IngestAck:
    return await fleet.ingest(drive.drive_id, body)


@router.post("/samples")
async def post_many(body: list[DriveBatch], fleet: FleetDep) -> list[IngestAck]:
    for b in body:  # every drive must exist before any batch is applied
        fleet.runtime(b.drive_id)
    acks = []
    for b in body:
        batch = SampleBatch.model_validate(b.model_dump(exclude={"drive_id"}))
        acks.append(await fleet.ingest(b.drive_id, batch))
    return acks
