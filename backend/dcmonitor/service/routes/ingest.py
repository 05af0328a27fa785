"""Sample ingest over HTTP: one drive's batch, or batches of several drives.

These routes describe the API (OpenAPI) and serve requests with a query string; the
requests themselves are answered by :mod:`dcmonitor.service.ingest_asgi` ahead of the
framework, with the same checks and answers.

The bodies are validated straight from the raw JSON bytes by pydantic-core
(one pass, no intermediate Python objects for the thousands of floats in a
batch); errors are the same 422 as for any other body, located under ``body``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

from fastapi import APIRouter, HTTPException, Request, Response
from fastapi.exceptions import RequestValidationError
from pydantic import TypeAdapter

from dcmonitor.service.batch import (
    BINARY_MEDIA_TYPE,
    parse_binary_body,
    parse_many,
    parse_one,
)
from dcmonitor.service.deps import PrincipalDep, WritableDriveDep
from dcmonitor.service.ingest import Ingestor
from dcmonitor.service.ingest_asgi import InvalidBody, check_whole, media_refusal, parse_body
from dcmonitor.service.schemas import DriveBatch, IngestAck, SampleBatch

router = APIRouter(prefix="/api/v1", tags=["ingest"])
T = TypeVar("T")
_ACKS = TypeAdapter(list[IngestAck])


def _json_body(schema: dict[str, Any], binary: bool = False) -> dict[str, Any]:
    """``openapi_extra`` declaring a required JSON request body of ``schema`` (and with
    ``binary``, the binary batch as well)."""
    content: dict[str, Any] = {"application/json": {"schema": schema}}
    if binary:
        content[BINARY_MEDIA_TYPE] = {"schema": {
            "type": "string", "format": "binary",
            "description": "the same batch in binary: a 40-byte little-endian header (magic "
            "DCMB, version 1 as u8, 3 padding bytes, seq u64, t0 f64 epoch s, dt f64 s, n u32, "
            "4 padding bytes), then va (V) and ia (A) as n float64 each"}}  # fmt: skip
    return {"requestBody": {"required": True, "content": content}}


async def _parse(request: Request, parse: Callable[[bytes], T],
                 binary: Callable[[bytes], T] | None = None) -> T:  # fmt: skip
    content_type = request.headers.get("content-type", "")
    refused = media_refusal(content_type, binary is not None)
    if refused is not None:
        raise HTTPException(415, refused)
    try:
        return parse_body(request.app.state.ingestor, await request.body(), content_type,
                          parse, binary)  # fmt: skip
    except InvalidBody as e:
        raise RequestValidationError(e.detail) from None


@router.post("/drives/{drive_id}/samples", response_model=IngestAck,
             openapi_extra=_json_body(SampleBatch.model_json_schema(), binary=True))  # fmt: skip
async def post_samples(request: Request, drive: WritableDriveDep) -> Response:
    """One batch of the drive's interval means; the answer carries its latest estimate."""
    batch = await _parse(request, parse_one, parse_binary_body)
    ingestor: Ingestor = request.app.state.ingestor  # the fleet, or in scale-out the stream
    ack = await ingestor.ingest(drive.drive_id, batch)
    # Serialised once by pydantic-core (FastAPI would validate the model again first).
    return Response(ack.model_dump_json(), media_type="application/json")


@router.post("/samples", response_model=list[IngestAck], openapi_extra=_json_body(
    {"type": "array", "items": DriveBatch.model_json_schema()}))  # fmt: skip
async def post_many(request: Request, p: PrincipalDep) -> Response:
    """Batches of several drives (a gateway serving many), applied in list order."""
    batches = await _parse(request, parse_many)
    ingestor: Ingestor = request.app.state.ingestor
    for b in batches:
        p.require_samples(b.drive_id or "")
    ids = await check_whole(ingestor, batches)  # all of them, before any is applied
    acks = [await ingestor.ingest(drive_id, b) for drive_id, b in zip(ids, batches, strict=True)]
    return Response(_ACKS.dump_json(acks), media_type="application/json")
