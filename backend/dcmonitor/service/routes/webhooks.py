"""Webhooks for alarm notifications: create, list, change, delete, their delivery log and
a test delivery. Admin only: a webhook's URL may carry a receiver's credentials.

Every alarm change (raised, escalated, eased, cleared) of a matching drive, kind and
level is POSTed as JSON, signed (``X-Dcmonitor-Signature``, see
``webhooks/signing.py``) with an ``Idempotency-Key`` that a retry repeats.
"""

from __future__ import annotations

import secrets
import time
from typing import Annotated, Any, Literal
from urllib.parse import urlsplit

import anyio.to_thread
import httpx2 as httpx
from fastapi import APIRouter, HTTPException, Path, Query, Request, Response, status
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ConfigDict, Field, field_validator

from dcmonitor.service.deps import AdminDep, FleetDep, StoreDep
from dcmonitor.service.schemas import DriveId
from dcmonitor.service.store import DeliveryRecord, WebhookRecord
from dcmonitor.service.webhooks.signing import new_secret

router = APIRouter(prefix="/api/v1/webhooks", tags=["webhooks"])

Kind = Literal["temperature", "current", "cooling"]
Level = Literal["warning", "trip", "ok"]
WebhookId = Annotated[str, Path(pattern=r"^wh_[0-9a-f]{12}$", description="webhook id")]


def _check_url(url: str) -> str:
    """An http(s) URL with a host that the HTTP client takes as it is."""
    try:
        u = urlsplit(url)
        u.port  # noqa: B018 (raises on a port out of range)
        httpx.URL(url)
    except Exception:  # noqa: BLE001 (whatever the parsers refuse)
        raise ValueError("not a URL the service can send to") from None
    if u.scheme not in ("http", "https") or not u.hostname:
        raise ValueError("expected an http:// or https:// URL with a host")
    return url


class WebhookIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    url: str = Field(max_length=2000, description="where alarm changes are POSTed")
    drive_id: DriveId | None = Field(None, description="one drive's alarms; null: every drive's")
    kinds: list[Kind] = Field(default_factory=list, description="alarm kinds; empty: all")
    levels: list[Level] = Field(
        default_factory=list,
        description="the new levels to notify of (ok: an alarm cleared); empty: all",
    )
    label: str = Field("", max_length=200)
    enabled: bool = True
    secret: str | None = Field(
        None, min_length=16, max_length=200,
        description="the HMAC-SHA256 signing secret; default: a new random one, shown once",
    )  # fmt: skip

    _url = field_validator("url")(_check_url)


class WebhookPatch(BaseModel):
    model_config = ConfigDict(extra="forbid")

    url: str | None = Field(None, max_length=2000)
    kinds: list[Kind] | None = None
    levels: list[Level] | None = None
    label: str | None = Field(None, max_length=200)
    enabled: bool | None = None

    @field_validator("url")
    @classmethod
    def _url(cls, v: str | None) -> str | None:
        return None if v is None else _check_url(v)


class Webhook(BaseModel):
    id: str
    url: str
    drive_id: str | None = Field(description="null: every drive")
    kinds: list[str]
    levels: list[str]
    label: str
    enabled: bool
    created_at: float = Field(description="epoch s")
    updated_at: float = Field(description="epoch s")


class WebhookCreated(Webhook):
    secret: str = Field(description="the signing secret: shown here only, store it")


class AttemptOut(BaseModel):
    n: int
    at: float = Field(description="epoch s")
    duration_s: float
    status: int | None = Field(description="the receiver's HTTP status; null: no answer")
    error: str | None


class DeliveryOut(BaseModel):
    id: int
    key: str = Field(description="the Idempotency-Key header: the same on every attempt")
    event: str = Field(description="alarm.raised | alarm.escalated | alarm.eased | "
                       "alarm.cleared | test")  # fmt: skip
    status: str = Field(description="pending | delivered | expired | cancelled")
    created_at: float = Field(description="when the alarm change queued it, epoch s")
    next_attempt_at: float | None = Field(description="epoch s; null unless pending")
    settled_at: float | None = Field(description="delivered, expired or cancelled at, epoch s")
    attempts: list[AttemptOut]
    payload: dict[str, Any]


def _out(h: WebhookRecord) -> Webhook:
    return Webhook(id=h.id, url=h.url, drive_id=h.drive_id, kinds=list(h.kinds),
                   levels=list(h.levels), label=h.label, enabled=h.enabled,
                   created_at=h.created_at, updated_at=h.updated_at)  # fmt: skip


def _delivery(d: DeliveryRecord) -> DeliveryOut:
    return DeliveryOut(id=d.id, key=d.key, event=d.event, status=d.status,
                       created_at=d.created_at, next_attempt_at=d.next_at,
                       settled_at=d.settled_at, payload=d.payload,
                       attempts=[AttemptOut(n=a.n, at=a.at, duration_s=a.duration_s,
                                            status=a.status, error=a.error)
                                 for a in d.attempts])  # fmt: skip


def _unknown_drive(drive_id: str) -> RequestValidationError:
    return RequestValidationError([{"loc": ("body", "drive_id"), "type": "value_error",
                                    "msg": f"no drive {drive_id}"}])  # fmt: skip


async def _get(store: Any, webhook_id: str) -> WebhookRecord:
    h: WebhookRecord | None = await anyio.to_thread.run_sync(store.webhook, webhook_id)
    if h is None:
        raise HTTPException(404, f"webhook {webhook_id} not found")
    return h


@router.post("", status_code=status.HTTP_201_CREATED)
async def create_webhook(_: AdminDep, body: WebhookIn, store: StoreDep,
                         fleet: FleetDep) -> WebhookCreated:  # fmt: skip
    if body.drive_id is not None and not fleet.has(body.drive_id):
        raise _unknown_drive(body.drive_id)
    now = time.time()
    h = WebhookRecord(f"wh_{secrets.token_hex(6)}", body.url, body.secret or new_secret(),
                      body.drive_id, tuple(dict.fromkeys(body.kinds)),
                      tuple(dict.fromkeys(body.levels)), body.label, body.enabled, now,
                      now)  # fmt: skip
    await anyio.to_thread.run_sync(store.create_webhook, h)
    return WebhookCreated(**_out(h).model_dump(), secret=h.secret)


@router.get("")
async def list_webhooks(_: AdminDep, store: StoreDep) -> list[Webhook]:
    return [_out(h) for h in await anyio.to_thread.run_sync(store.webhooks)]


@router.get("/{webhook_id}")
async def get_webhook(_: AdminDep, webhook_id: WebhookId, store: StoreDep) -> Webhook:
    return _out(await _get(store, webhook_id))


@router.patch("/{webhook_id}")
async def patch_webhook(_: AdminDep, webhook_id: WebhookId, body: WebhookPatch,
                        store: StoreDep) -> Webhook:  # fmt: skip
    h = await _get(store, webhook_id)
    given = body.model_dump(exclude_unset=True)
    if any(given.get(k, 0) is None for k in ("url", "kinds", "levels", "label", "enabled")):
        field = next(k for k in given if given[k] is None)
        raise RequestValidationError([{"loc": ("body", field), "type": "value_error",
                                       "msg": f"{field} may be changed, not removed"}])  # fmt: skip
    new = WebhookRecord(h.id, given.get("url", h.url), h.secret, h.drive_id,
                        tuple(dict.fromkeys(given.get("kinds", h.kinds))),
                        tuple(dict.fromkeys(given.get("levels", h.levels))),
                        given.get("label", h.label), given.get("enabled", h.enabled),
                        h.created_at, time.time())  # fmt: skip
    if not await anyio.to_thread.run_sync(store.update_webhook, new):
        raise HTTPException(404, f"webhook {webhook_id} not found")
    return _out(new)


@router.delete("/{webhook_id}", status_code=status.HTTP_204_NO_CONTENT)
async def delete_webhook(_: AdminDep, webhook_id: WebhookId, store: StoreDep) -> Response:
    """The webhook goes; what it still owed is cancelled (and stays in no log)."""
    if not await anyio.to_thread.run_sync(store.delete_webhook, webhook_id, time.time()):
        raise HTTPException(404, f"webhook {webhook_id} not found")
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.get("/{webhook_id}/deliveries")
async def delivery_log(
    _: AdminDep, webhook_id: WebhookId, store: StoreDep,
    limit: Annotated[int, Query(ge=1, le=1000, description="newest first")] = 100,
) -> list[DeliveryOut]:  # fmt: skip
    """The webhook's deliveries, newest first, with every attempt's outcome."""
    await _get(store, webhook_id)
    log = await anyio.to_thread.run_sync(store.delivery_log, webhook_id, limit)
    return [_delivery(d) for d in log]


@router.post("/{webhook_id}/test", status_code=status.HTTP_202_ACCEPTED)
async def test_delivery(_: AdminDep, webhook_id: WebhookId, store: StoreDep,
                        request: Request) -> dict[str, str]:  # fmt: skip
    """Queue a ``test`` event to the webhook (commissioning a receiver): delivered, retried
    and logged like an alarm change."""
    await _get(store, webhook_id)
    now = time.time()
    key = secrets.token_hex(16)
    payload = {"type": "test", "id": key, "webhook_id": webhook_id, "queued_at": now}
    await anyio.to_thread.run_sync(store.queue_delivery, webhook_id, key, "test", payload, now)
    dispatcher = getattr(request.app.state, "webhooks", None)
    if dispatcher is not None:
        dispatcher.poke()
    return {"key": key}
