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
    batches = [(b.drive_id, SampleBatch.model_validate(b.model_dump(exclude={"drive_id"})))
               for b in body]  # fmt: skip
    # Checked whole (drives, sizes, seq and time order within the list) before any is applied.
    last_t: dict[str, float] = {}
    for drive_id, batch in batches:
        fleet.check(drive_id, batch, last_t.get(drive_id))
        last_t[drive_id] = batch.t0 + batch.dt * (len(batch.va) - 1)
    return [await fleet.ingest(drive_id, batch) for drive_id, batch in batches]
