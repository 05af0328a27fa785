"""The two ingest routes on plain ASGI, ahead of the framework.

A batch a second per drive makes ingest nearly every request the service gets, and
FastAPI's middleware stack, routing and dependency resolution cost more than
filtering the thousand samples in it (measured: 144 us of CPU per request for an
empty FastAPI endpoint against 48 us on plain ASGI, same server). So
``POST /api/v1/drives/{id}/samples`` and ``POST /api/v1/samples`` without a query
string are answered here, with the same checks in the same order and the same
answers as the routes in :mod:`dcmonitor.service.routes.ingest` (which still serve
their OpenAPI description, and any request with a query string: its 422 names the
unknown parameter). Everything else goes to the app unchanged.
"""

from __future__ import annotations

import functools
import json
import math
import re
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any, TypeVar

from pydantic import ValidationError

from dcmonitor.service.auth import AuthError, Principal, RateLimited, admit, bearer
from dcmonitor.service.batch import (
    BINARY_MEDIA_TYPE,
    Batch,
    BinaryBatchError,
    parse_binary_body,
    parse_many,
    parse_one,
)
from dcmonitor.service.refusals import DriveNotFound, refusal
from dcmonitor.service.schemas import field_errors

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

_ONE_PATH = re.compile(r"/api/v1/drives/([A-Za-z0-9_.-]{1,64})/samples")
_MANY_PATH = "/api/v1/samples"
T = TypeVar("T")


class Refused(Exception):
    """An answer other than the ack: status, JSON detail and extra headers."""

    def __init__(self, status: int, detail: Any, headers: list[tuple[bytes, bytes]] | None = None
                 ) -> None:  # fmt: skip
        super().__init__(status, detail)
        self.status, self.detail, self.headers = status, detail, headers or []


def is_binary(content_type: str) -> bool:
    return content_type.split(";", 1)[0].strip().lower() == BINARY_MEDIA_TYPE


def is_json(content_type: str) -> bool:
    media = content_type.split(";", 1)[0].strip().lower()
    return media == "application/json" or (media.startswith("application/") and
                                           media.endswith("+json"))  # fmt: skip


@functools.lru_cache(maxsize=64)  # a gateway sends the same header every time
def media_refusal(content_type: str, binary: bool) -> str | None:
    """The 415 message for a body of ``content_type``; None if it is JSON (or with
    ``binary``, a binary batch). JSON only, otherwise: a text/plain POST is a CORS "simple
    request" that any web page could send from an operator's browser without a
    preflight."""
    if is_json(content_type) or (binary and is_binary(content_type)):
        return None
    return (f"content-type: {content_type or 'none'!s}; batches are application/json"
            + (f" or {BINARY_MEDIA_TYPE}" if binary else ""))  # fmt: skip


class InvalidBody(ValueError):
    """A body refused by the schema: ``detail`` as the 422 lists it (loc, msg, type)."""

    def __init__(self, detail: list[dict[str, Any]]) -> None:
        super().__init__(detail)
        self.detail = detail


def parse_body(ingestor: Any, body: bytes, content_type: str, parse: Callable[[bytes], T],
               binary: Callable[[bytes], T] | None = None) -> T:  # fmt: skip
    """``body`` parsed by ``parse`` (or ``binary`` for a binary batch); a refusal is
    counted and raised as :class:`InvalidBody` located under ``body``."""
    try:
        if binary is not None and is_binary(content_type):
            return binary(body)
        return parse(body)
    except ValidationError as e:
        ingestor.count_rejected("invalid")
        raise InvalidBody(field_errors(e, ("body",))) from None
    except BinaryBatchError as e:
        ingestor.count_rejected("invalid")
        raise InvalidBody([{**x, "loc": ["body", *x["loc"]]} for x in e.errors]) from None


async def check_whole(ingestor: Any, batches: list[Batch]) -> list[str]:
    """Every batch of a multi-drive body checked (the drive exists; sizes, seq and time
    order, within the list too) before any is applied; their drive ids. Raises refusals."""
    ids = [b.drive_id or "" for b in batches]  # every one has its id (the schema's)
    last_t: dict[str, float] = {}
    for drive_id, b in zip(ids, batches, strict=True):
        if not await ingestor.exists(drive_id):
            raise DriveNotFound(drive_id)
        ingestor.check(drive_id, b, last_t.get(drive_id))
        last_t[drive_id] = b.t_end
    await ingestor.precheck(list(zip(ids, batches, strict=True)))
    return ids


def _auth_refusal(e: AuthError | RateLimited) -> Refused:
    if isinstance(e, RateLimited):
        return Refused(429, str(e), [(b"retry-after", str(math.ceil(e.retry_after_s)).encode())])
    headers = [(b"www-authenticate", b"Bearer")] if e.status == 401 else []
    return Refused(e.status, e.detail, headers)


class IngestFastPath:
    """Wraps the ASGI ``app`` (whose ``state`` holds the fleet, auth and limiter once its
    lifespan has run); ``max_body_bytes`` as the app's own limit."""

    def __init__(self, app: ASGIApp, state: Any, max_body_bytes: int) -> None:
        self.app, self.state, self.max_body = app, state, max_body_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope["method"] == "POST" and not scope["query_string"]:
            path, root = scope["path"], scope.get("root_path", "")
            if root and path.startswith(root):  # mounted below a prefix
                path = path[len(root) :]
            if path == _MANY_PATH:
                return await self._answer(self._many, None, scope, receive, send)
            m = _ONE_PATH.fullmatch(path)
            if m is not None:
                return await self._answer(self._one, m.group(1), scope, receive, send)
        await self.app(scope, receive, send)

    async def _answer(self, handler: Callable[..., Awaitable[bytes]], drive_id: str | None,
                      scope: Scope, receive: Receive, send: Send) -> None:  # fmt: skip
        headers: dict[bytes, bytes] = {}
        for k, v in scope["headers"]:
            headers.setdefault(k, v)  # the first of a repeated header, as Starlette's get()
        extra: list[tuple[bytes, bytes]] = []
        try:
            length = headers.get(b"content-length")  # the framework's body limit comes first
            if length is not None and length.isdigit() and int(length) > self.max_body:
                raise self._too_large()
            status, body = 200, await handler(drive_id, scope, headers, receive)
        except Refused as r:
            status, extra = r.status, r.headers
            body = json.dumps({"detail": r.detail}, ensure_ascii=False,
                              separators=(",", ":")).encode()  # fmt: skip
        await send({"type": "http.response.start", "status": status, "headers": [
            (b"content-type", b"application/json"),
            (b"content-length", str(len(body)).encode()), *extra]})  # fmt: skip
        await send({"type": "http.response.body", "body": body})

    def _principal(self, scope: Scope, headers: dict[bytes, bytes]) -> Principal:
        client = scope.get("client")
        try:
            return admit(self.state.auth, self.state.limiter,
                         bearer(_text(headers.get(b"authorization"))),
                         client[0] if client else None)  # fmt: skip
        except (AuthError, RateLimited) as e:
            raise _auth_refusal(e) from None

    async def _body(self, headers: dict[bytes, bytes], receive: Receive,
                    binary: bool = False) -> bytes:  # fmt: skip
        """The body, within the size limit (413) and of a JSON content type (415; with
        ``binary``, ``BINARY_MEDIA_TYPE`` too)."""
        refused = media_refusal(_text(headers.get(b"content-type")) or "", binary)
        if refused is not None:
            raise Refused(415, refused)
        parts: list[bytes] = []
        size, more = 0, True
        while more:
            message = await receive()
            if message["type"] == "http.disconnect":
                raise Refused(400, "the client disconnected before the body ended")
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_body:
                raise self._too_large()
            parts.append(chunk)
            more = message.get("more_body", False)
        return parts[0] if len(parts) == 1 else b"".join(parts)

    def _too_large(self) -> Refused:
        return Refused(413, f"request body exceeds {self.max_body} bytes (max_body_bytes)")

    def _parse(self, body: bytes, headers: dict[bytes, bytes], parse: Callable[[bytes], Any],
               binary: Callable[[bytes], Any] | None = None) -> Any:  # fmt: skip
        try:
            return parse_body(self.state.ingestor, body,
                              _text(headers.get(b"content-type")) or "", parse, binary)  # fmt: skip
        except InvalidBody as e:
            raise Refused(422, e.detail) from None

    async def _ingest(self, drive_id: str, batch: Batch) -> bytes:
        """The batch's ack, JSON (``IngestAck``)."""
        try:
            ack: bytes = await self.state.ingestor.ingest_json(drive_id, batch)
        except Exception as e:
            why = refusal(e)
            if why is None:
                raise  # a 500, as the framework would answer
            raise Refused(why[0], why[1]) from None
        return ack

    async def _one(self, drive_id: str, scope: Scope, headers: dict[bytes, bytes],
                   receive: Receive) -> bytes:  # fmt: skip
        """``POST /api/v1/drives/{drive_id}/samples``: the ack with the latest estimate."""
        ingestor = self.state.ingestor
        p = self._principal(scope, headers)
        try:
            p.require_samples(drive_id)
        except AuthError as e:
            ingestor.count_rejected("forbidden")
            raise _auth_refusal(e) from None
        if not await ingestor.exists(drive_id):
            raise Refused(404, str(DriveNotFound(drive_id)))
        body = await self._body(headers, receive, binary=True)
        batch = self._parse(body, headers, parse_one, parse_binary_body)
        return await self._ingest(drive_id, batch)

    async def _many(self, _: None, scope: Scope, headers: dict[bytes, bytes],
                    receive: Receive) -> bytes:  # fmt: skip
        """``POST /api/v1/samples``: batches of several drives, checked whole, then applied
        in list order."""
        ingestor = self.state.ingestor
        p = self._principal(scope, headers)
        batches: list[Batch] = self._parse(await self._body(headers, receive), headers,
                                           parse_many)  # fmt: skip
        try:
            for b in batches:
                p.require_samples(b.drive_id or "")
        except AuthError as e:
            raise _auth_refusal(e) from None
        try:
            ids = await check_whole(ingestor, batches)
        except Exception as e:
            why = refusal(e)
            if why is None:
                raise
            raise Refused(why[0], why[1]) from None
        acks = [await self._ingest(d, b) for d, b in zip(ids, batches, strict=True)]
        return b"[" + b",".join(acks) + b"]"


def _text(value: bytes | None) -> str | None:
    return None if value is None else value.decode("latin-1")
