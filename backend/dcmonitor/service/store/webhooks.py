"""Webhooks and their outbox: what to notify of alarm changes, and every delivery owed.

An alarm change and the deliveries it owes commit in one transaction
(:func:`enqueue_alarm`, called where the alarm is written): a committed alarm
change is never without its deliveries, whatever crashes afterwards. Each
delivery carries an idempotency key made of its webhook and its alarm change, so
the same change queued twice (a batch re-applied) is one delivery, and a retry is
recognisable as one. A dispatcher claims due deliveries for a lease
(:meth:`WebhookStore.claim_deliveries`), so that dispatchers of several nodes on
one PostgreSQL never send the same delivery at once; a dispatcher that dies
mid-delivery loses its claim when the lease runs out, and the delivery is retried
with the same key.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from dcmonitor.service.store.base import AlarmUpdate

if TYPE_CHECKING:
    from dcmonitor.service.store.sql import Conn, Dialect

#: The alarm kinds and levels a webhook may ask for ("ok": an alarm cleared).
ALARM_KINDS = ("temperature", "current", "cooling")
ALARM_LEVELS = ("warning", "trip", "ok")
_ORDER = ("ok", "warning", "trip")
#: The unit of each kind's value and threshold.
UNITS = {"temperature": "K", "current": "A", "cooling": "K"}


def schema(double: str, serial: str) -> str:
    """The tables, in a dialect's types (``serial``: an auto-numbered primary key)."""
    return f"""
CREATE TABLE IF NOT EXISTS webhooks (
    id TEXT PRIMARY KEY, url TEXT NOT NULL, secret TEXT NOT NULL, drive_id TEXT,
    kinds TEXT NOT NULL, levels TEXT NOT NULL, label TEXT NOT NULL, enabled INTEGER NOT NULL,
    created_at {double} NOT NULL, updated_at {double} NOT NULL
);
CREATE TABLE IF NOT EXISTS webhook_deliveries (
    id {serial}, webhook_id TEXT NOT NULL, key TEXT NOT NULL, event TEXT NOT NULL,
    payload TEXT NOT NULL, created_at {double} NOT NULL, status TEXT NOT NULL,
    attempts INTEGER NOT NULL DEFAULT 0, next_at {double} NOT NULL, claimed_until {double},
    settled_at {double}, last_status INTEGER, last_error TEXT,
    UNIQUE (webhook_id, key)
);
CREATE INDEX IF NOT EXISTS webhook_due ON webhook_deliveries (status, next_at);
CREATE INDEX IF NOT EXISTS webhook_log ON webhook_deliveries (webhook_id, id);
CREATE INDEX IF NOT EXISTS webhook_pending ON webhook_deliveries (webhook_id, id)
    WHERE status = 'pending';
CREATE TABLE IF NOT EXISTS webhook_attempts (
    delivery_id BIGINT NOT NULL, n INTEGER NOT NULL, at {double} NOT NULL,
    duration_s {double} NOT NULL, status INTEGER, error TEXT, PRIMARY KEY (delivery_id, n)
);
"""


@dataclass(frozen=True)
class WebhookRecord:
    """Where to send which alarm changes: every drive's (``drive_id`` None) or one's;
    ``kinds`` and ``levels`` empty: all of them. Times epoch s."""

    id: str
    url: str
    secret: str
    drive_id: str | None
    kinds: tuple[str, ...]
    levels: tuple[str, ...]
    label: str
    enabled: bool
    created_at: float
    updated_at: float

    def wants(self, drive_id: str, kind: str, level: str) -> bool:
        return (self.enabled and (self.drive_id is None or self.drive_id == drive_id)
                and (not self.kinds or kind in self.kinds)
                and (not self.levels or level in self.levels))  # fmt: skip


@dataclass(frozen=True)
class Delivery:
    """A delivery claimed for sending: its ``attempt`` (1 for the first) and its hook."""

    id: int
    webhook_id: str
    key: str
    payload: str
    attempt: int
    created_at: float
    url: str
    secret: str
    claimed_until: float = 0.0  # the claim's end, epoch s: settling is fenced by it


@dataclass(frozen=True)
class Attempt:
    n: int
    at: float  # epoch s
    duration_s: float
    status: int | None  # the receiver's HTTP status; None: no answer (``error`` says why)
    error: str | None


@dataclass(frozen=True)
class DeliveryRecord:
    """One delivery in a webhook's log; ``status``: pending, delivered, expired or cancelled."""

    id: int
    key: str
    event: str
    payload: dict[str, Any]
    created_at: float
    status: str
    attempts: list[Attempt]
    next_at: float | None
    settled_at: float | None


_HOOK_COLS = "id, url, secret, drive_id, kinds, levels, label, enabled, created_at, updated_at"


def _hook(row: tuple[Any, ...]) -> WebhookRecord:
    kinds, levels = tuple(json.loads(row[4])), tuple(json.loads(row[5]))
    return WebhookRecord(row[0], row[1], row[2], row[3], kinds, levels, row[6], bool(row[7]),
                         row[8], row[9])  # fmt: skip


def event_name(previous: str, level: str) -> str:
    """``alarm.raised``, ``.escalated``, ``.eased`` or ``.cleared``."""
    if level == "ok":
        return "alarm.cleared"
    if previous == "ok":
        return "alarm.raised"
    return "alarm.escalated" if _ORDER.index(level) > _ORDER.index(previous) else "alarm.eased"


def idempotency_key(webhook_id: str, drive_id: str, a: AlarmUpdate,
                    drive_created_at: float = 0.0) -> str:  # fmt: skip
    """The same for the same webhook and alarm change, whoever queues it and how often; a
    drive deleted and made again under its id (``drive_created_at``, epoch s) is another."""
    text = f"{webhook_id}|{drive_id}|{drive_created_at!r}|{a.kind}|{a.level}|{a.t!r}"
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def enqueue_alarm(c: Conn, drive_id: str, a: AlarmUpdate, previous: str) -> None:
    """In the alarm change's transaction: a delivery for every webhook that wants it."""
    hooks = [_hook(r) for r in c.execute(
        f"SELECT {_HOOK_COLS} FROM webhooks WHERE enabled = 1 AND (drive_id IS NULL OR "
        "drive_id = ?)", (drive_id,)).fetchall()]  # fmt: skip
    hooks = [h for h in hooks if h.wants(drive_id, a.kind, a.level)]
    if not hooks:
        return
    row = c.execute("SELECT config, created_at FROM drives WHERE id = ?", (drive_id,)).fetchone()
    name = json.loads(row[0]).get("name", "") if row is not None else ""
    created = float(row[1]) if row is not None else 0.0
    now = time.time()
    event = event_name(previous, a.level)
    for h in hooks:
        key = idempotency_key(h.id, drive_id, a, created)
        payload = {"type": event, "id": key, "webhook_id": h.id, "drive_id": drive_id,
                   "drive_name": name, "t": a.t, "queued_at": now,
                   "alarm": {"kind": a.kind, "level": a.level, "previous_level": previous,
                             "value": a.value, "threshold": a.threshold,
                             "unit": UNITS.get(a.kind, "")}}  # fmt: skip
        c.execute("INSERT INTO webhook_deliveries (webhook_id, key, event, payload, created_at,"
                  " status, next_at) VALUES (?, ?, ?, ?, ?, 'pending', ?)"
                  " ON CONFLICT (webhook_id, key) DO NOTHING",
                  (h.id, key, event, json.dumps(payload), now, now))  # fmt: skip


class WebhookStore:
    """The webhook methods of :class:`~dcmonitor.service.store.sql.SqlStore`."""

    dialect: Dialect

    if TYPE_CHECKING:

        def _write(self, fn: Any) -> Any: ...
        def _reader(self) -> Any: ...

    def create_webhook(self, h: WebhookRecord) -> None:
        def fn(c: Conn) -> None:
            c.execute(f"INSERT INTO webhooks ({_HOOK_COLS}) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                      (h.id, h.url, h.secret, h.drive_id, json.dumps(list(h.kinds)),
                       json.dumps(list(h.levels)), h.label, int(h.enabled), h.created_at,
                       h.updated_at))  # fmt: skip

        self._write(fn)

    def update_webhook(self, h: WebhookRecord) -> bool:
        def fn(c: Conn) -> bool:
            cur = c.execute("UPDATE webhooks SET url = ?, drive_id = ?, kinds = ?, levels = ?,"
                            " label = ?, enabled = ?, updated_at = ? WHERE id = ?",
                            (h.url, h.drive_id, json.dumps(list(h.kinds)),
                             json.dumps(list(h.levels)), h.label, int(h.enabled), h.updated_at,
                             h.id))  # fmt: skip
            return bool(cur.rowcount == 1)

        return bool(self._write(fn))

    def delete_webhook(self, webhook_id: str, at: float) -> bool:
        """The webhook, and what it still owed: cancelled (its log stays until purged)."""

        def fn(c: Conn) -> bool:
            c.execute("UPDATE webhook_deliveries SET status = 'cancelled', settled_at = ?"
                      " WHERE webhook_id = ? AND status = 'pending'", (at, webhook_id))  # fmt: skip
            return bool(c.execute("DELETE FROM webhooks WHERE id = ?", (webhook_id,)).rowcount)

        return bool(self._write(fn))

    def webhook(self, webhook_id: str) -> WebhookRecord | None:
        row = self._reader().execute(f"SELECT {_HOOK_COLS} FROM webhooks WHERE id = ?",
                                     (webhook_id,)).fetchone()  # fmt: skip
        return None if row is None else _hook(row)

    def webhooks(self) -> list[WebhookRecord]:
        rows = self._reader().execute(f"SELECT {_HOOK_COLS} FROM webhooks ORDER BY created_at, id")
        return [_hook(r) for r in rows.fetchall()]

    def queue_delivery(self, webhook_id: str, key: str, event: str,
                       payload: dict[str, Any], at: float) -> bool:  # fmt: skip
        """A delivery made outside an alarm change (a test event); False if ``key`` is
        queued already."""

        def fn(c: Conn) -> bool:
            cur = c.execute("INSERT INTO webhook_deliveries (webhook_id, key, event, payload,"
                            " created_at, status, next_at) SELECT id, ?, ?, ?, ?, 'pending', ?"
                            " FROM webhooks WHERE id = ? ON CONFLICT (webhook_id, key) DO NOTHING",
                            (key, event, json.dumps(payload), at, at, webhook_id))  # fmt: skip
            return bool(cur.rowcount == 1)

        return bool(self._write(fn))

    def claim_deliveries(self, now: float | None, lease_s: float, limit: int,
                         expire_s: float = math.inf) -> list[Delivery]:  # fmt: skip
        """Up to ``limit`` due deliveries, oldest first, claimed for ``lease_s`` from ``now``
        (None: the writer's clock when it runs, so a wait for the writer does not eat into
        the lease). A delivery claimed by another dispatcher whose lease runs is left to it.
        Only the oldest pending delivery of each enabled webhook is ever due: a webhook's
        deliveries go one at a time and in order, and a receiver that fails or hangs holds
        up only its own. First, deliveries older than ``expire_s`` expire, and those of a
        webhook deleted meanwhile are cancelled: nothing stays pending for ever."""
        lock = " FOR UPDATE OF d SKIP LOCKED" if self.dialect.name == "postgresql" else ""

        def fn(c: Conn) -> list[Delivery]:
            t = time.time() if now is None else now
            if math.isfinite(expire_s):
                c.execute("UPDATE webhook_deliveries SET status = 'expired', settled_at = ?"
                          " WHERE status = 'pending' AND created_at < ?"
                          " AND (claimed_until IS NULL OR claimed_until < ?)",
                          (t, t - expire_s, t))  # fmt: skip
            c.execute("UPDATE webhook_deliveries SET status = 'cancelled', settled_at = ?"
                      " WHERE status = 'pending' AND webhook_id NOT IN (SELECT id FROM webhooks)",
                      (t,))  # fmt: skip
            until = t + lease_s
            rows = c.execute(
                "UPDATE webhook_deliveries SET claimed_until = ?, attempts = attempts + 1"
                " WHERE id IN (SELECT d.id FROM webhook_deliveries d"
                " JOIN (SELECT MIN(id) AS id FROM webhook_deliveries WHERE status = 'pending'"
                " GROUP BY webhook_id) h ON h.id = d.id"
                " JOIN webhooks w ON w.id = d.webhook_id AND w.enabled = 1"
                " WHERE d.next_at <= ? AND (d.claimed_until IS NULL OR d.claimed_until < ?)"
                f" ORDER BY d.id LIMIT ?{lock})"
                " RETURNING id, webhook_id, key, payload, attempts, created_at",
                (until, t, t, limit)).fetchall()  # fmt: skip
            if not rows:
                return []
            ids = sorted({r[1] for r in rows})
            hooks = {h[0]: (h[1], h[2]) for h in c.execute(
                f"SELECT id, url, secret FROM webhooks WHERE id IN ({', '.join('?' * len(ids))})",
                ids).fetchall()}  # fmt: skip
            return [Delivery(r[0], r[1], r[2], r[3], r[4], r[5], *hooks[r[1]], until)
                    for r in sorted(rows)]  # fmt: skip

        result: list[Delivery] = self._write(fn)
        return result

    def settle_delivery(self, d: Delivery, attempt: Attempt, delivered: bool,
                        next_at: float | None) -> None:  # fmt: skip
        """Record ``attempt``; the delivery is done (``delivered``), due again at
        ``next_at``, or expired (neither)."""
        status = "delivered" if delivered else ("pending" if next_at is not None else "expired")

        def fn(c: Conn) -> None:
            c.execute("INSERT INTO webhook_attempts VALUES (?, ?, ?, ?, ?, ?)"
                      " ON CONFLICT (delivery_id, n) DO NOTHING",
                      (d.id, attempt.n, attempt.at, attempt.duration_s, attempt.status,
                       attempt.error))  # fmt: skip
            # Fenced: only the claim that made this attempt settles it (a claim that ran
            # out was taken by another, whose attempt counts instead).
            c.execute("UPDATE webhook_deliveries SET status = ?, next_at = ?, claimed_until ="
                      " NULL, settled_at = ?, last_status = ?, last_error = ? WHERE id = ?"
                      " AND status = 'pending' AND attempts = ? AND claimed_until = ?",
                      (status, next_at if next_at is not None else attempt.at,
                       None if status == "pending" else attempt.at + attempt.duration_s,
                       attempt.status, attempt.error, d.id, d.attempt,
                       d.claimed_until))  # fmt: skip

        self._write(fn)

    def delivery_log(self, webhook_id: str, limit: int = 100) -> list[DeliveryRecord]:
        """The webhook's newest ``limit`` deliveries, newest first, with their attempts."""
        r = self._reader()
        rows = r.execute("SELECT id, key, event, payload, created_at, status, next_at,"
                         " settled_at FROM webhook_deliveries WHERE webhook_id = ?"
                         " ORDER BY id DESC LIMIT ?", (webhook_id, limit)).fetchall()  # fmt: skip
        if not rows:
            return []
        ids = [row[0] for row in rows]
        marks = ", ".join("?" * len(ids))
        attempts: dict[int, list[Attempt]] = {}
        for a in r.execute(f"SELECT delivery_id, n, at, duration_s, status, error FROM"
                           f" webhook_attempts WHERE delivery_id IN ({marks}) ORDER BY"
                           " delivery_id, n", ids).fetchall():  # fmt: skip
            attempts.setdefault(a[0], []).append(Attempt(a[1], a[2], a[3], a[4], a[5]))
        return [DeliveryRecord(row[0], row[1], row[2], json.loads(row[3]), row[4], row[5],
                               attempts.get(row[0], []),
                               row[6] if row[5] == "pending" else None, row[7])
                for row in rows]  # fmt: skip

    def purge_deliveries(self, before: float) -> int:
        """Deliveries settled before ``before`` (epoch s), and their attempts."""

        def fn(c: Conn) -> int:
            c.execute("DELETE FROM webhook_attempts WHERE delivery_id IN (SELECT id FROM"
                      " webhook_deliveries WHERE status <> 'pending' AND settled_at < ?)",
                      (before,))  # fmt: skip
            return int(c.execute("DELETE FROM webhook_deliveries WHERE status <> 'pending'"
                                 " AND settled_at < ?", (before,)).rowcount)  # fmt: skip

        return int(self._write(fn))
