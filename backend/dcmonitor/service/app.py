"""The FastAPI application: ``create_app(settings)``."""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from functools import partial
from typing import Any

import anyio.to_thread
from fastapi import Depends, FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import Receive, Scope, Send

from dcmonitor.estimation.estimator import InvalidSamplesError
from dcmonitor.service.auth import Authenticator, AuthError, RateLimited, RateLimiter
from dcmonitor.service.batch import parse_many, parse_one
from dcmonitor.service.deps import refuse_unknown_query
from dcmonitor.service.fleet import Fleet
from dcmonitor.service.forecast import ForecastCache
from dcmonitor.service.heap import settle
from dcmonitor.service.ingest_asgi import IngestFastPath
from dcmonitor.service.metrics import Metrics
from dcmonitor.service.raw_buffer import SpanError
from dcmonitor.service.refusals import DriveExists, DriveNotFound, TimeWentBack, refusal
from dcmonitor.service.routes import (
    alarms,
    commissioning,
    dashboard,
    drives,
    forecasts,
    ingest,
    live,
    operations,
    plant,
    readings,
    session,
    stream,
    webhooks,
)
from dcmonitor.service.runtime import DriveRuntime
from dcmonitor.service.schemas import ERROR_RESPONSES, DriveConfig, Estimate
from dcmonitor.service.settings import Settings
from dcmonitor.service.shards.mesh import Mesh
from dcmonitor.service.shards.route import ShardRouter
from dcmonitor.service.shards.supervisor import Place
from dcmonitor.service.store import Store, StoreError, open_store
from dcmonitor.service.webhooks.dispatcher import WebhookDispatcher

log = logging.getLogger("dcmonitor.app")
#: How often old history is deleted, s.
PURGE_EVERY_S = 3600.0


async def _purge_periodically(store: Store, settings: Settings) -> None:
    """Retention: full-resolution history for ``history_retention_days``, the rollup longer."""
    while True:
        now = time.time()
        try:
            rows, blocks = await anyio.to_thread.run_sync(
                store.purge, now - settings.history_retention_days * 86400.0,
                now - settings.rollup_retention_days * 86400.0)  # fmt: skip
            if rows or blocks:
                log.info("retention: %d history rows and %d rollup blocks deleted", rows, blocks)
            await anyio.to_thread.run_sync(  # the webhook log ages with the history
                store.purge_deliveries, now - settings.history_retention_days * 86400.0
            )
        except StoreError as e:
            log.warning("retention: %s", e)
        await asyncio.sleep(PURGE_EVERY_S)


async def _scale_out(settings: Settings, store: Store, fleet: Fleet) -> tuple[Any, Any]:
    """Connect an ingest and API node to the stream: batches are published to it, and
    the workers' estimates reach this node's live push from the live subjects."""
    import nats.errors

    from dcmonitor.service.jetstream import bus
    from dcmonitor.service.jetstream.stream_ingest import StreamIngest, StreamUnavailable

    settings.check_scale_out()
    assert settings.nats_url is not None
    nc, js = await bus.connect(settings.nats_url, "dcmonitor-api")
    await bus.ensure_stream(js, settings)
    ingestor = StreamIngest(js, store, settings.partitions, settings.max_batch_samples,
                            ensure=lambda: bus.ensure_stream(js, settings))  # fmt: skip
    ingestor.metrics = fleet.metrics

    loaded = {d: fleet.runtime(d) for d in fleet.ids()}  # resumed from their checkpoints
    fleet.remote, fleet.owns = {}, lambda _: False  # the workers own every drive

    async def live(msg: Any) -> None:
        drive_id = msg.subject[len(bus.LIVE) + 1 :]
        try:
            est = Estimate.model_validate_json(msg.data)
        except ValueError:
            log.warning("live: a malformed estimate for %s", drive_id)
            return
        if fleet.remote is not None and fleet.has(drive_id):
            fleet.remote[drive_id] = est
            if fleet.live.wants(drive_id):
                fleet.live.publish(drive_id, est.model_dump(), alarms_changed=False)

    async def changed(msg: Any) -> None:  # a drive created, reconfigured or deleted anywhere
        drive_id = msg.data.decode()
        ingestor.forget(drive_id)
        await fleet.refresh(drive_id)

    async def tell(drive_id: str) -> None:
        ingestor.forget(drive_id)  # this node's next batch for it: the new record's
        await nc.publish(bus.CHANGED, drive_id.encode())

    async def command(drive_id: str, request: dict[str, Any]) -> dict[str, Any]:
        p = bus.partition_of(drive_id, settings.partitions)
        try:
            msg = await nc.request(f"{bus.COMMANDS}.{p}",
                                   json.dumps({"drive_id": drive_id, **request}).encode(),
                                   timeout=bus.COMMAND_TIMEOUT_S)  # fmt: skip
        except (nats.errors.NoRespondersError, nats.errors.TimeoutError) as e:
            raise StreamUnavailable(f"no worker answered for partition {p} (one is taking it "
                                    "over); retry") from e  # fmt: skip
        answer: dict[str, Any] = json.loads(msg.data)
        if answer.get("status") == 404:
            raise DriveNotFound(drive_id)
        if answer.get("status") == 422 and "field" in answer:
            raise SpanError(str(answer["field"]), str(answer["error"]))
        if "error" in answer:
            raise StreamUnavailable(f"the drive's worker: {answer['error']}")
        result: dict[str, Any] = answer["result"]
        return result

    await nc.subscribe(f"{bus.LIVE}.>", cb=live)
    await _seed_remote(fleet, store, loaded)
    await nc.subscribe(bus.CHANGED, cb=changed)
    fleet.on_change, fleet.command = tell, command
    # A part of a raw span in one answer, well within the server's message limit.
    fleet.raw_part_samples = max(1000, int(nc.max_payload * 0.6) // 32)
    return nc, ingestor


async def _seed_remote(fleet: Fleet, store: Store, loaded: dict[str, DriveRuntime]) -> None:
    """Until a worker publishes anew, each drive's estimate on a scale-out API node is its
    last committed checkpoint's: a drive with no batch since the node started is shown all
    the same (live snapshot, OPC UA, the fleet's forecasts). Run once subscribed to the
    live subjects, so that an estimate published meanwhile is kept (it is newer); a drive
    whose worker committed since this node loaded it is read afresh."""
    assert fleet.remote is not None
    for drive_id, rt in loaded.items():
        if drive_id in fleet.remote:
            continue
        est = rt.estimate()
        stats = await anyio.to_thread.run_sync(store.ingest_stats, drive_id)
        if stats is not None and stats.last_seq != rt.last_seq:
            est = await fleet.checkpoint_estimate(drive_id)
        if est is not None and drive_id not in fleet.remote and fleet.has(drive_id):
            fleet.remote[drive_id] = est


def warm_up_kernels() -> None:
    """Compile (or load from numba's cache) everything a batch runs before the port opens:
    the body scanner, the EKF, the cold calibrator's mean and the thermal limits."""
    body = b'{"seq":0,"t0":1000.001,"dt":0.001,"va":[1.0,2.0],"ia":[0.5,0.25]}'
    parse_many(b'[{"drive_id":"w",' + body[1:] + b"]")
    batch = parse_one(body)
    rt = DriveRuntime.build("warm-up", DriveConfig())
    rt.apply(batch, 1.0, rt.estimator.snapshot())
    rt.estimate()


async def _no_others() -> list[list[Any]]:
    return []


def create_app(settings: Settings | None = None, place: Place | None = None,
               settle_heap: bool = False) -> FastAPI:  # fmt: skip
    """The service; ``place``: which process of a sharded service this is (None: the
    only one). ``settle_heap``: a process that serves until it stops (``dcmonitor
    serve``) freezes what it holds once started (:func:`dcmonitor.service.heap.settle`);
    not an app of the tests, whose process creates hundreds."""
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        store = open_store(settings.database_url)
        fleet = Fleet(store, settings.history_resolution_s, settings.waveform_buffer_s,
                      max_batch_samples=settings.max_batch_samples,
                      hot_start_rise_k=settings.hot_start_rise_k,
                      raw_buffer_s=settings.raw_buffer_s)  # fmt: skip
        router = mesh = None
        if place is not None:  # this process applies its share of the drives
            router = ShardRouter(fleet, settings.max_batch_samples)
            mesh = Mesh(place.run_dir, place.index, place.count, router.handle)
            router.attach(mesh)
        fleet.load()
        # Compile (or load from numba's cache) the EKF kernel before serving: a first batch
        # must not wait seconds for it, nor a gateway time out meanwhile.
        await anyio.to_thread.run_sync(warm_up_kernels)
        app.state.settings, app.state.store, app.state.fleet = settings, store, fleet
        app.state.forecasts = ForecastCache()
        fleet.metrics = Metrics(fleet.metrics_view)
        app.state.ingestor = fleet
        app.state.gather_counters = _no_others
        if router is not None and mesh is not None:
            app.state.ingestor, app.state.gather_counters = router, router.gather_counters
            await mesh.start()
            await mesh.wait_for_peers()  # the port opens once every process has loaded
            router.announce_loaded()
        nats_conn = None
        if settings.nats_url:  # scale-out: an ingest and API node
            nats_conn, app.state.ingestor = await _scale_out(settings, store, fleet)
        app.state.auth = Authenticator(store, anonymous_read=settings.anonymous_read)
        app.state.limiter = RateLimiter(settings.rate_limit_per_s, settings.rate_limit_burst)
        first = place is None or place.index == 0  # what the service does once: the first
        # OPC UA first: a port it cannot have stops the start before anything else runs.
        opcua = None
        if settings.opcua_url and first:  # one OPC UA server per node, whatever owns a drive
            from dcmonitor.service.opcua.server import OpcUaServer

            settings.check_opcua()
            opcua = OpcUaServer(settings.opcua_url, settings.opcua_cert_dir, fleet,
                                app.state.auth, insecure=settings.opcua_insecure,
                                stale_s=settings.opcua_stale_s)  # fmt: skip
            await opcua.start()
        purger = asyncio.create_task(_purge_periodically(store, settings)) if first else None
        mqtt_ingest = None
        if settings.mqtt_url and first:
            from dcmonitor.service.mqtt import MqttIngest

            mqtt_ingest = MqttIngest(settings.mqtt_url, settings.mqtt_topic, app.state.ingestor,
                                     app.state.auth, asyncio.get_running_loop(),
                                     limiter=app.state.limiter)  # fmt: skip
            mqtt_ingest.start()
        dispatcher = None
        if first or settings.nats_url:  # every scale-out API node shares the outbox
            dispatcher = WebhookDispatcher(store, settings.webhook_timeout_s,
                                           settings.webhook_expire_s,
                                           settings.webhook_retry_base_s,
                                           settings.webhook_retry_max_s)  # fmt: skip
            counter = fleet.metrics.webhooks
            dispatcher.on_attempt = lambda outcome: counter.labels(outcome).inc()
            dispatcher.start()
            fleet.on_alarms = dispatcher.poke
        app.state.webhooks = dispatcher
        if settle_heap:  # what exists now lives as long as the service
            settle()
        try:
            yield
        finally:
            if opcua is not None:
                await opcua.stop()
            if dispatcher is not None:
                await dispatcher.stop()
            if mqtt_ingest is not None:
                await anyio.to_thread.run_sync(mqtt_ingest.stop)
            if purger is not None:
                purger.cancel()
            if mesh is not None:
                await mesh.close()
            if nats_conn is not None:
                await nats_conn.close()
            store.close()

    app = _App(title="dcmonitor", version="1", lifespan=lifespan,
                  dependencies=[Depends(refuse_unknown_query)], responses=ERROR_RESPONSES,
                  max_body_size=settings.max_body_bytes)  # fmt: skip
    routers = (session, drives, commissioning, ingest, readings, stream, alarms, live,
               operations, webhooks, plant, forecasts)  # fmt: skip
    for module in routers:
        router = module.router
        app.include_router(router)
    dashboard.mount(app, settings.frontend_dir)

    @app.exception_handler(AuthError)
    async def auth_failed(_: Request, exc: AuthError) -> JSONResponse:
        headers = {"www-authenticate": "Bearer"} if exc.status == 401 else None
        return JSONResponse({"detail": exc.detail}, status_code=exc.status, headers=headers)

    @app.exception_handler(RateLimited)
    async def rate_limited(_: Request, exc: RateLimited) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=429,
                            headers={"retry-after": str(math.ceil(exc.retry_after_s))})  # fmt: skip

    @app.exception_handler(DriveExists)
    async def exists(_: Request, exc: DriveExists) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=409)

    @app.exception_handler(RequestValidationError)
    async def bad_request(_: Request, exc: RequestValidationError) -> JSONResponse:
        # Field, message and type only: an echoed input may be huge or NaN (not JSON).
        detail = [{"loc": list(e["loc"]), "msg": e["msg"], "type": e["type"]} for e in exc.errors()]
        return JSONResponse({"detail": detail}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> Response:
        if exc.status_code == 400 and exc.detail == "There was an error parsing the body":
            # FastAPI's answer to a body that is not UTF-8 JSON: a 422 naming it, as for any
            # other malformed JSON.
            issue = {"loc": ["body"], "msg": "not valid UTF-8 JSON", "type": "json_invalid"}
            return JSONResponse({"detail": [issue]}, status_code=422)
        return await http_exception_handler(request, exc)

    async def refused(_: Request, exc: Exception) -> JSONResponse:
        status, message, _reason = refusal(exc) or (500, str(exc), "")
        return JSONResponse({"detail": message}, status_code=status)

    # The same statuses and messages as the WebSocket and MQTT answers (refusals.refusal).
    for exc_type in (InvalidSamplesError, TimeWentBack, DriveNotFound, StoreError):
        app.add_exception_handler(exc_type, refused)

    app.fast_path = IngestFastPath(partial(FastAPI.__call__, app), app.state,
                                   settings.max_body_bytes)  # fmt: skip
    return app


class _App(FastAPI):
    """The FastAPI app behind :class:`IngestFastPath`: sample ingest is answered ahead of
    the framework's middleware and routing, everything else by FastAPI."""

    fast_path: IngestFastPath | None = None

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if self.fast_path is None:
            await super().__call__(scope, receive, send)
        else:
            await self.fast_path(scope, receive, send)
