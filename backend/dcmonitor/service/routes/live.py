"""Live push to browsers: ``WS /api/v1/live?drives=a,b`` (all drives without the parameter).

Each message is ``{"type": "estimates", "estimates": [...], "alarms_changed": bool}``:
the newest estimate (as ``GET …/estimate`` returns it, ``temperature_sd_k`` included) of
every drive that changed since the last message, at most
one message per ``live_interval_s``. The first message holds every subscribed
drive's present estimate, so a page is complete before the next update.
``{"type": "heartbeat"}`` comes when there has been nothing to send for 5 s. Every
message carries ``server_time`` (epoch s), so a browser can tell an estimate's age
without trusting its own clock.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from dcmonitor.service.auth import AuthError, RateLimited
from dcmonitor.service.deps import ws_principal, ws_recheck, ws_refuse
from dcmonitor.service.fleet import Fleet

router = APIRouter(prefix="/api/v1", tags=["live"])

#: Close code for a subscriber whose send stalled (it fell behind) and was dropped.
CLOSE_TOO_SLOW = 4008
#: Close code for a subscription the service does not understand (reads as 422).
CLOSE_INVALID = 4422
#: A send that has not completed after this long drops the subscriber, s.
SEND_TIMEOUT_S = 10.0
#: With nothing to send for this long, a ``{"type": "heartbeat"}`` tells the browser
#: the connection is alive (a quiet fleet is not a lost connection), s.
HEARTBEAT_S = 5.0


@router.websocket("/live")
async def live(ws: WebSocket) -> None:
    fleet: Fleet = ws.app.state.fleet
    interval_s: float = ws.app.state.settings.live_interval_s
    accepted = await ws_principal(ws)
    if accepted is None:
        return
    p = accepted[0]
    unknown = sorted(set(ws.query_params) - {"drives"})
    param = ws.query_params.get("drives")
    if unknown or (param is not None and not param.strip(",")):
        what = f"unknown query parameter {', '.join(unknown)}" if unknown else "drives: empty"
        await ws.send_json({"error": f"{what} (this socket takes: drives)",
                            "status": 422})  # fmt: skip
        await ws.close(code=CLOSE_INVALID)
        return
    drives = frozenset(d for d in param.split(",") if d) if param else None
    try:
        p.require_role("admin", "viewer", "anonymous")
    except AuthError as e:
        await ws_refuse(ws, e)
        return
    sub = fleet.live.subscribe(drives)
    closed = asyncio.ensure_future(_until_disconnect(ws))
    try:
        first: list[dict[str, Any]] = []
        for drive_id in sorted(drives) if drives is not None else fleet.ids():
            try:
                est = fleet.estimate(drive_id)
            except LookupError:
                continue
            if est is not None:
                first.append(est.model_dump())
        sub.pending = {}  # the snapshot supersedes anything published meanwhile
        if not await _send(ws, {"type": "estimates", "estimates": first, "alarms_changed": True,
                                "server_time": time.time()}):  # fmt: skip
            return
        while True:
            ready = asyncio.ensure_future(sub.ready.wait())
            done, _ = await asyncio.wait({ready, closed}, timeout=HEARTBEAT_S,
                                         return_when=asyncio.FIRST_COMPLETED)  # fmt: skip
            if closed in done:
                ready.cancel()
                return
            if ready not in done:
                ready.cancel()
                if not await _send(ws, {"type": "heartbeat", "server_time": time.time()}):
                    return
                continue
            try:
                ws_recheck(ws)  # a revoked token stops the push too
            except AuthError as e:
                await ws_refuse(ws, e)
                return
            except RateLimited:
                pass  # pushes are the service's, not the browser's requests
            if not await _send(ws, sub.take() | {"server_time": time.time()}):
                return
            # Coalesce: whatever arrives during the interval goes out in one message.
            await asyncio.wait({closed}, timeout=interval_s)
            if closed.done():
                return
    except WebSocketDisconnect:
        return
    finally:
        closed.cancel()
        fleet.live.unsubscribe(sub)


async def _send(ws: WebSocket, msg: dict[str, Any]) -> bool:
    """Send, or drop a browser that takes longer than ``SEND_TIMEOUT_S`` (False)."""
    try:
        await asyncio.wait_for(ws.send_json(msg), timeout=SEND_TIMEOUT_S)
    except TimeoutError:
        await ws.close(code=CLOSE_TOO_SLOW)
        return False
    return True


async def _until_disconnect(ws: WebSocket) -> None:
    """Read (and ignore) what the browser sends until it disconnects."""
    while (await ws.receive())["type"] != "websocket.disconnect":
        pass
