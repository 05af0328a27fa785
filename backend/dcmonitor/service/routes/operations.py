"""For operations: Prometheus metrics and a health check."""

from __future__ import annotations

import anyio.to_thread
from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import PlainTextResponse
from prometheus_client import CONTENT_TYPE_LATEST

from dcmonitor.service.deps import PrincipalDep

router = APIRouter(tags=["operations"])


@router.get("/metrics", response_class=PlainTextResponse,
            responses={200: {"content": {"text/plain": {}}}})  # fmt: skip
async def metrics(request: Request, p: PrincipalDep) -> PlainTextResponse:
    """Prometheus text format: ingest counters, rejections by reason, ingest latency, and per
    drive the temperature (degC, K), speed (rad/s), current and limit (A), time to limit and
    estimate age (s), observability and active alarms. A viewer or admin token scrapes it."""
    p.require_role("admin", "viewer", "anonymous")
    # A sharded service: the counters of its other processes too, so that any process's
    # answer is the whole service's.
    others = await request.app.state.gather_counters()
    body = await anyio.to_thread.run_sync(request.app.state.fleet.metrics.exposition, others)
    return PlainTextResponse(body, media_type=CONTENT_TYPE_LATEST)


@router.get("/healthz", response_class=PlainTextResponse,
            responses={200: {"content": {"text/plain": {}}}})  # fmt: skip
async def healthz(request: Request) -> PlainTextResponse:
    """``ok`` when the service answers and its store can be read (no token: for probes)."""
    store = request.app.state.store
    try:
        await anyio.to_thread.run_sync(store.list_drives)
    except Exception as e:
        raise HTTPException(503, f"store: {e}") from None
    return PlainTextResponse("ok")
