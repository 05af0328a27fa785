"""Sample ingest over WebSocket: the same batch objects, one ack (or error) per message."""

from __future__ import annotations

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from pydantic import ValidationError

from dcmonitor.service.auth import AuthError, RateLimited
from dcmonitor.service.batch import parse_one
from dcmonitor.service.deps import (
    ws_principal,
    ws_recheck,
    ws_refuse,
)
from dcmonitor.service.ingest import Ingestor
from dcmonitor.service.refusals import DriveNotFound, refusal
from dcmonitor.service.schemas import field_errors

router = APIRouter(prefix="/api/v1", tags=["ingest"])

#: Close code for an unknown drive (application range 4000-4999; 4404 reads as 404).
CLOSE_UNKNOWN_DRIVE = 4404


@router.websocket("/drives/{drive_id}/stream")
async def stream(ws: WebSocket, drive_id: str) -> None:
    ingestor: Ingestor = ws.app.state.ingestor
    accepted = await ws_principal(ws)
    if accepted is None:
        return
    p = accepted[0]
    try:
        p.require_samples(drive_id)
    except AuthError as e:
        await ws_refuse(ws, e)
        return
    if not await ingestor.exists(drive_id):
        await ws.send_json({"error": str(DriveNotFound(drive_id)), "status": 404})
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
                await ws_refuse(ws, e)
                return
            try:
                batch = parse_one(text)
            except ValidationError as e:
                ingestor.count_rejected("invalid")
                await ws.send_json({"error": "invalid batch", "status": 422,
                                    "detail": field_errors(e)})  # fmt: skip
                continue
            try:
                ack = await ingestor.ingest(drive_id, batch, transport="ws")
            except Exception as e:
                refused = refusal(e)
                if refused is None:
                    raise
                await ws.send_json({"seq": batch.seq, "error": refused[1], "status": refused[0]})
                if isinstance(e, DriveNotFound):  # deleted while streaming
                    await ws.close(code=CLOSE_UNKNOWN_DRIVE)
                    return
                continue
            await ws.send_json({"seq": ack.seq, "accepted": ack.accepted,
                                "duplicate": ack.duplicate})  # fmt: skip
    except WebSocketDisconnect:
        return
