"""Sample ingest over WebSocket: the same batch objects, one ack (or error) per message."""

from __future__ import annotations

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from pydantic import ValidationError

from dcmonitor.estimation.estimator import InvalidSamplesError
from dcmonitor.service.auth import AuthError, RateLimited
from dcmonitor.service.deps import (
    CLOSE_FORBIDDEN,
    CLOSE_RATE_LIMITED,
    CLOSE_UNAUTHORIZED,
    ws_principal,
    ws_recheck,
    ws_refuse,
)
from dcmonitor.service.fleet import DriveNotFound, Fleet, TimeWentBack
from dcmonitor.service.schemas import SampleBatch
from dcmonitor.service.store import StoreError

router = APIRouter(prefix="/api/v1", tags=["ingest"])

#: Close code for an unknown drive (application range 4000-4999; 4404 reads as 404).
CLOSE_UNKNOWN_DRIVE = 4404


@router.websocket("/drives/{drive_id}/stream")
async def stream(ws: WebSocket, drive_id: str) -> None:
    fleet: Fleet = ws.app.state.fleet
    accepted = await ws_principal(ws)
    if accepted is None:
        return
    p = accepted[0]
    try:
        p.require_samples(drive_id)
    except AuthError as e:
        await ws_refuse(ws, e)
        return
    try:
        fleet.runtime(drive_id)
    except DriveNotFound as e:
        await ws.send_json({"error": str(e), "status": 404})
        await ws.close(code=CLOSE_UNKNOWN_DRIVE)
        return
    try:
        while True:
            msg = await ws.receive()
            if msg["type"] == "websocket.disconnect":
                return
            text = msg.get("text")
            if text is None:
                await ws.send_json({"error": "batches are JSON text frames", "status": 422})
                continue
            try:
                ws_recheck(ws)  # revoked since the handshake, or over its rate: closed
            except (AuthError, RateLimited) as e:
                status = e.status if isinstance(e, AuthError) else 429
                await ws.send_json({"error": str(e), "status": status})
                await ws.close(code={401: CLOSE_UNAUTHORIZED, 403: CLOSE_FORBIDDEN}.get(
                    status, CLOSE_RATE_LIMITED))  # fmt: skip
                return
            try:
                batch = SampleBatch.model_validate_json(text)
            except ValidationError as e:
                if fleet.metrics is not None:
                    fleet.metrics.rejected.labels("invalid").inc()
                errors = [{"loc": list(x["loc"]), "msg": x["msg"]} for x in e.errors()]
                await ws.send_json({"error": "invalid batch", "status": 422, "detail": errors})
                continue
            try:
                ack = await fleet.ingest(drive_id, batch, transport="ws")
            except InvalidSamplesError as e:
                await ws.send_json({"seq": batch.seq, "error": str(e), "status": 422})
                continue
            except TimeWentBack as e:
                await ws.send_json({"seq": batch.seq, "error": str(e), "status": 409})
                continue
            except StoreError as e:
                await ws.send_json({"seq": batch.seq, "error": f"storage unavailable: {e}",
                                    "status": 503})  # fmt: skip
                continue
            except DriveNotFound as e:  # deleted while streaming
                await ws.send_json({"seq": batch.seq, "error": str(e), "status": 404})
                await ws.close(code=CLOSE_UNKNOWN_DRIVE)
                return
            await ws.send_json({"seq": ack.seq, "accepted": ack.accepted,
                                "duplicate": ack.duplicate})  # fmt: skip
    except WebSocketDisconnect:
        return
