"""Live push to browsers: ``WS /api/v1/live?drives=a,b`` (all drives without the parameter)."""

from __future__ import annotations

import asyncio

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from dcmonitor.service.fleet import Fleet

router = APIRouter(prefix="/api/v1", tags=["live"])

#: Close code for a subscriber that fell behind and was dropped.
CLOSE_TOO_SLOW = 4008


@router.websocket("/live")
async def live(ws: WebSocket) -> None:
    fleet: Fleet = ws.app.state.fleet
    param = ws.query_params.get("drives")
    drives = frozenset(d for d in param.split(",") if d) if param else None
    await ws.accept()
    sub = fleet.live.subscribe(drives)
    try:
        # The present state first, so a page is complete before the next update.
        for drive_id in sorted(drives) if drives is not None else fleet.ids():
            try:
                est = fleet.runtime(drive_id).estimate()
            except LookupError:
                continue
            if est is not None:
                await ws.send_json({"type": "estimate", **est.model_dump()})
        # Wait for an update or for the browser to go away, whichever comes first.
        closed = asyncio.ensure_future(_until_disconnect(ws))
        try:
            while True:
                nxt = asyncio.ensure_future(sub.queue.get())
                done, _ = await asyncio.wait({nxt, closed}, return_when=asyncio.FIRST_COMPLETED)
                if closed in done:
                    nxt.cancel()
                    return
                msg = nxt.result()
                if msg is None:
                    await ws.close(code=CLOSE_TOO_SLOW)
                    return
                await ws.send_json(msg)
        finally:
            closed.cancel()
    except WebSocketDisconnect:
        return
    finally:
        fleet.live.unsubscribe(sub)


async def _until_disconnect(ws: WebSocket) -> None:
    """Read (and ignore) what the browser sends until it disconnects."""
    while (await ws.receive())["type"] != "websocket.disconnect":
        pass
