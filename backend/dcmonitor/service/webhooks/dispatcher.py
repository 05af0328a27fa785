"""Delivers the webhook outbox (``store/webhooks.py``), on the event loop, off ingest.

The alarm changes' deliveries are committed with the alarms; this task claims the
due ones, POSTs each (signed, with its idempotency key) and records the outcome: a
2xx delivers it; anything else, no answer within ``timeout_s`` included, schedules
the next attempt after a doubling delay, until ``expire_s`` after the change, when it
expires. A webhook's deliveries go one at a time, in order, so a stuck receiver
holds up its own deliveries and nothing else: ingest never waits for a receiver
(the requests are coroutines with a deadline, not threads), and other webhooks go on.
Several dispatchers (API nodes on one PostgreSQL) share the outbox by claims.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable

import anyio.to_thread
import httpx2 as httpx

from dcmonitor.service.store import Attempt, Delivery, Store
from dcmonitor.service.webhooks.signing import SIGNATURE_HEADER, retry_delay_s, signature

log = logging.getLogger("dcmonitor.webhooks")

#: With nothing announced, the outbox is looked at this often, s (deliveries due again,
#: and those another process of a sharded service or a scale-out worker queued).
POLL_S = 0.5
#: Deliveries in flight at once, each to a different webhook.
CONCURRENCY = 16
USER_AGENT = "dcmonitor-webhooks/1"


class WebhookDispatcher:
    """``timeout_s``: one attempt's deadline; ``expire_s``: how long a delivery is tried;
    ``retry_base_s``/``retry_max_s``: the first and the longest delay between attempts."""

    def __init__(self, store: Store, timeout_s: float = 10.0, expire_s: float = 86400.0,
                 retry_base_s: float = 1.0, retry_max_s: float = 600.0) -> None:  # fmt: skip
        self.store, self.timeout_s, self.expire_s = store, timeout_s, expire_s
        self.retry_base_s, self.retry_max_s = retry_base_s, retry_max_s
        self._wake = asyncio.Event()
        self._inflight: set[asyncio.Task[None]] = set()
        self._task: asyncio.Task[None] | None = None
        # No proxies from the environment: a receiver is reached as configured.
        self._http = httpx.AsyncClient(timeout=timeout_s, follow_redirects=False,
                                       trust_env=False,
                                       headers={"user-agent": USER_AGENT})  # fmt: skip
        #: Called with each attempt's outcome: delivered, retrying or expired (metrics).
        self.on_attempt: Callable[[str], None] | None = None

    def start(self) -> None:
        self._task = asyncio.create_task(self._run())

    async def stop(self) -> None:
        """Stop; a delivery cut short keeps its claim until the lease runs out, and is
        then sent again (with the same key)."""
        tasks = [t for t in (self._task, *self._inflight) if t is not None]
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await t
        await self._http.aclose()

    def poke(self) -> None:
        """Deliveries were queued here: look now rather than at the next poll."""
        self._wake.set()

    async def _run(self) -> None:
        while True:
            try:
                free = CONCURRENCY - len(self._inflight)
                if free > 0:
                    lease = self.timeout_s + 5.0  # the attempt, and its settling
                    claimed = await anyio.to_thread.run_sync(
                        self.store.claim_deliveries, None, lease, free, self.expire_s)  # fmt: skip
                    for d in claimed:
                        task = asyncio.create_task(self._deliver(d))
                        self._inflight.add(task)
                        task.add_done_callback(self._done)
            except Exception:  # noqa: BLE001 (a store error: logged, the next poll retries)
                log.exception("webhooks: claiming deliveries failed")
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._wake.wait(), POLL_S)
            self._wake.clear()

    async def _post(self, url: str, body: bytes, headers: dict[str, str]) -> int:
        """The receiver's status; its body is not read (a receiver's answer is its status)."""
        async with self._http.stream("POST", url, content=body, headers=headers) as r:
            return int(r.status_code)

    def _done(self, task: asyncio.Task[None]) -> None:
        self._inflight.discard(task)
        self._wake.set()  # its webhook's next delivery may be due now

    async def _deliver(self, d: Delivery) -> None:
        body = d.payload.encode()
        now = time.time()
        headers = {"content-type": "application/json", "idempotency-key": d.key,
                   "x-dcmonitor-delivery": d.key, "x-dcmonitor-attempt": str(d.attempt),
                   SIGNATURE_HEADER.lower(): signature(d.secret, int(now), body)}  # fmt: skip
        t0 = time.monotonic()
        status: int | None = None
        error: str | None = None
        try:
            status = await asyncio.wait_for(self._post(d.url, body, headers), self.timeout_s)
            if not 200 <= status < 300:
                error = f"HTTP {status}"
        except TimeoutError:
            error = f"no answer within {self.timeout_s:g} s"
        except Exception as e:  # noqa: BLE001 (any failure is an attempt that failed: it is
            # recorded, retried and in the end expires, rather than killing the delivery)
            error = f"{type(e).__name__}: {e}"[:500]
        duration = time.monotonic() - t0
        delivered = error is None
        next_at = None
        if not delivered:
            at = time.time() + retry_delay_s(d.attempt, self.retry_base_s, self.retry_max_s)
            if at < d.created_at + self.expire_s:
                next_at = at
            log.warning("webhook %s: delivery %s attempt %d failed (%s); %s", d.webhook_id,
                        d.key, d.attempt, error,
                        "retrying" if next_at is not None else "expired")  # fmt: skip
        if self.on_attempt is not None:
            self.on_attempt("delivered" if delivered else
                            "retrying" if next_at is not None else "expired")  # fmt: skip
        attempt = Attempt(d.attempt, now, duration, status, error)
        try:
            await anyio.to_thread.run_sync(self.store.settle_delivery, d, attempt, delivered,
                                           next_at)  # fmt: skip
        except Exception:  # noqa: BLE001 (the claim runs out; the delivery is tried again)
            log.exception("webhooks: recording delivery %s failed", d.key)
            return
        if next_at is not None:  # on time, not at the next poll after it
            asyncio.get_running_loop().call_later(max(0.0, next_at - time.time()), self.poke)
