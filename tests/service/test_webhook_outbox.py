"""The webhook outbox in the store, on real SQLite and PostgreSQL: an alarm change and its
deliveries commit together, once; claims give each webhook one delivery at a time, in
order, and never the same one to two dispatchers at once."""

from __future__ import annotations

import threading
import time

from dcmonitor.service.store import (
    AlarmUpdate,
    Attempt,
    DriveRecord,
    Store,
    WebhookRecord,
    open_store,
)
from dcmonitor.service.store.webhooks import event_name, idempotency_key
from dcmonitor.service.webhooks.signing import new_secret, retry_delay_s, signature, verify


def hook(id_: str, drive_id: str | None = None, kinds: tuple[str, ...] = (),
         levels: tuple[str, ...] = (), enabled: bool = True) -> WebhookRecord:  # fmt: skip
    now = time.time()
    return WebhookRecord(id_, f"http://127.0.0.1:9/{id_}", new_secret(), drive_id, kinds, levels,
                         "", enabled, now, now)  # fmt: skip


def alarm(kind: str, level: str, t: float) -> AlarmUpdate:
    return AlarmUpdate(kind, level, 42.0, 40.0, t)


def setup(store: Store) -> float:
    for d in ("a", "b"):
        store.create_drive(DriveRecord(d, {"name": f"drive {d}"}, 1.0, 1.0))
    return time.time() - 100.0


def test_each_alarm_change_queues_one_delivery_per_matching_webhook(store_url: str) -> None:
    store = open_store(store_url)
    t = setup(store)
    store.create_webhook(hook("wh_000000000001"))  # every drive, every change
    store.create_webhook(hook("wh_000000000002", drive_id="b"))  # drive b only
    store.create_webhook(hook("wh_000000000003", kinds=("current",), levels=("trip",)))
    store.create_webhook(hook("wh_000000000004", enabled=False))
    changes = [alarm("temperature", "warning", t), alarm("temperature", "trip", t + 1),
               alarm("current", "trip", t + 2), alarm("temperature", "warning", t + 3),
               alarm("temperature", "ok", t + 4)]  # fmt: skip
    for k, a in enumerate(changes):
        store.commit_batch("a", k, [], {"seq": k}, alarms=[a])
    # The same batch's alarm change again (a replay): its deliveries exist already.
    store.commit_batch("a", 2, [], {"seq": 2}, alarms=[alarm("current", "trip", t + 2)])
    log1 = store.delivery_log("wh_000000000001")
    assert [d.event for d in reversed(log1)] == ["alarm.raised", "alarm.escalated",
                                                 "alarm.raised", "alarm.eased",
                                                 "alarm.cleared"]  # fmt: skip
    first = log1[-1].payload
    assert first["drive_id"] == "a" and first["drive_name"] == "drive a"
    assert first["alarm"] == {"kind": "temperature", "level": "warning", "previous_level": "ok",
                              "value": 42.0, "threshold": 40.0, "unit": "K"}  # fmt: skip
    assert first["id"] == log1[-1].key == idempotency_key("wh_000000000001", "a", changes[0], 1.0)
    assert store.delivery_log("wh_000000000002") == []
    assert [d.payload["alarm"]["kind"] for d in store.delivery_log("wh_000000000003")] == [
        "current"]  # fmt: skip
    assert store.delivery_log("wh_000000000004") == []
    assert all(d.status == "pending" and d.attempts == [] for d in log1)
    store.close()


def test_claims_go_one_at_a_time_per_webhook_in_order_and_retries_keep_the_key(
    store_url: str,
) -> None:
    store = open_store(store_url)
    t = setup(store)
    store.create_webhook(hook("wh_00000000000a"))
    store.create_webhook(hook("wh_00000000000b"))
    for k in range(3):
        store.commit_batch("a", k, [], {}, alarms=[alarm("current", ("trip", "ok")[k % 2], t + k)])
    now = time.time()
    got = store.claim_deliveries(now, 30.0, 10)
    # The oldest of each webhook only; nothing more while they are out.
    assert sorted(d.webhook_id for d in got) == ["wh_00000000000a", "wh_00000000000b"]
    assert all(d.attempt == 1 for d in got)
    assert store.claim_deliveries(now, 30.0, 10) == []
    a = next(d for d in got if d.webhook_id == "wh_00000000000a")
    b = next(d for d in got if d.webhook_id == "wh_00000000000b")
    # a fails: due again later, and then the same delivery (its key) comes back first.
    store.settle_delivery(a, Attempt(1, now, 0.01, 500, "HTTP 500"), False, now + 5.0)
    store.settle_delivery(b, Attempt(1, now, 0.01, 204, None), True, None)
    nxt = store.claim_deliveries(now, 30.0, 10)
    assert [(d.webhook_id, d.attempt) for d in nxt] == [("wh_00000000000b", 1)]  # b's second
    assert store.claim_deliveries(now + 5.0, 30.0, 10)[0].key == a.key
    log = {d.key: d for d in store.delivery_log("wh_00000000000a")}
    assert log[a.key].attempts[0].status == 500 and log[a.key].status == "pending"
    assert store.delivery_log("wh_00000000000b")[-1].status == "delivered"
    # A claim whose dispatcher died runs out, and the delivery is claimed again.
    assert store.claim_deliveries(now + 5.0 + 31.0, 30.0, 10)[0].key == a.key
    store.close()


def test_an_expired_delivery_lets_the_next_go_and_a_deleted_webhook_cancels(store_url: str) -> None:
    store = open_store(store_url)
    t = setup(store)
    store.create_webhook(hook("wh_0000000000c1"))
    store.commit_batch("a", 0, [], {}, alarms=[alarm("temperature", "warning", t)])
    store.commit_batch("a", 1, [], {}, alarms=[alarm("temperature", "ok", t + 1)])
    now = time.time()
    (d,) = store.claim_deliveries(now, 30.0, 10)
    store.settle_delivery(d, Attempt(1, now, 0.01, None, "ConnectError"), False, None)
    (d2,) = store.claim_deliveries(now, 30.0, 10)
    assert d2.key != d.key
    assert [x.status for x in store.delivery_log("wh_0000000000c1")] == ["pending", "expired"]
    assert store.delete_webhook("wh_0000000000c1", now)
    assert [x.status for x in store.delivery_log("wh_0000000000c1")] == ["cancelled", "expired"]
    store.settle_delivery(d2, Attempt(2, now, 0.01, 200, None), True, None)  # too late
    assert store.delivery_log("wh_0000000000c1")[0].status == "cancelled"
    assert store.purge_deliveries(now + 1.0) == 2 and store.delivery_log("wh_0000000000c1") == []
    store.close()


def test_two_dispatchers_never_claim_the_same_delivery(store_url: str) -> None:
    stores = [open_store(store_url) for _ in range(2)]
    t = setup(stores[0])
    for k in range(20):
        stores[0].create_webhook(hook(f"wh_{k:012x}"))
    stores[0].commit_batch("a", 0, [], {}, alarms=[alarm("current", "trip", t)])
    claimed: list[list[int]] = [[], []]
    go = threading.Barrier(2)

    def claim(i: int) -> None:
        go.wait()
        for _ in range(10):
            claimed[i] += [d.id for d in stores[i].claim_deliveries(time.time(), 30.0, 3)]

    threads = [threading.Thread(target=claim, args=(i,)) for i in range(2)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert sorted(claimed[0] + claimed[1]) == sorted(set(claimed[0] + claimed[1]))
    assert len(claimed[0]) + len(claimed[1]) == 20  # all of them, each once
    for s in stores:
        s.close()


def test_signature_and_retry_delays() -> None:
    secret, body = new_secret(), b'{"type":"test"}'
    header = signature(secret, 1_800_000_000, body)
    assert verify(secret, header, body, now=1_800_000_100)
    assert not verify(secret, header, body + b" ", now=1_800_000_100)  # another body
    assert not verify(new_secret(), header, body, now=1_800_000_100)  # another secret
    assert not verify(secret, header, body, now=1_800_000_000 + 301)  # replayed late
    assert not verify(secret, "v1=abc", body, now=1_800_000_000)  # malformed
    delays = [retry_delay_s(n, 1.0, 60.0) for n in range(1, 10)]
    assert 1.0 <= delays[0] <= 1.2 and 2.0 <= delays[1] <= 2.4 and 60.0 <= delays[-1] <= 72.0
    assert event_name("ok", "warning") == "alarm.raised"
    assert event_name("warning", "trip") == "alarm.escalated"
    assert event_name("trip", "warning") == "alarm.eased"
    assert event_name("trip", "ok") == "alarm.cleared"


def test_nothing_stays_pending_for_ever_and_a_lapsed_claim_cannot_settle(store_url: str) -> None:
    store = open_store(store_url)
    t = setup(store)
    for h in ("wh_0000000000d1", "wh_0000000000d2", "wh_0000000000d3"):
        store.create_webhook(hook(h))
    store.commit_batch("a", 0, [], {}, alarms=[alarm("current", "trip", t)])
    now = time.time()
    # A webhook disabled: its deliveries wait (and are not sent) ...
    h2 = store.webhook("wh_0000000000d2")
    assert h2 is not None
    store.update_webhook(WebhookRecord(**{**h2.__dict__, "enabled": False}))
    # ... one deleted while its delivery was being queued: cancelled, not left behind.
    store.delete_webhook("wh_0000000000d3", now)
    assert not store.queue_delivery("wh_0000000000d3", "k", "test", {}, now)  # gone: refused
    got = store.claim_deliveries(now, 30.0, 10)
    assert [d.webhook_id for d in got] == ["wh_0000000000d1"]
    # The claim lapses; another dispatcher claims it: the first one's settling is void.
    (late,) = got
    (again,) = store.claim_deliveries(now + 31.0, 30.0, 10)
    assert again.key == late.key and again.attempt == 2
    store.settle_delivery(late, Attempt(1, now, 31.0, 204, None), True, None)
    assert store.delivery_log("wh_0000000000d1")[0].status == "pending"  # not by the late one
    store.settle_delivery(again, Attempt(2, now + 31, 0.01, 204, None), True, None)
    assert store.delivery_log("wh_0000000000d1")[0].status == "delivered"
    # Past their expiry, the waiting ones (the disabled webhook's) expire at the next claim.
    assert store.claim_deliveries(now + 100.0, 30.0, 10, expire_s=50.0) == []
    assert [d.status for d in store.delivery_log("wh_0000000000d2")] == ["expired"]
    store.close()


def test_a_long_backlog_behind_a_failing_webhook_is_claimed_by_its_head(store_url: str) -> None:
    """Thousands of deliveries queued behind one that keeps failing: each claim finds that
    head (and only it), among thousands delivered before."""
    store = open_store(store_url)
    t = setup(store)
    store.create_webhook(hook("wh_0000000000e1"))
    for k in range(3000):
        store.commit_batch("a", k, [], {}, alarms=[alarm("current", ("trip", "ok")[k % 2], t + k)])
    now = time.time()
    for _ in range(2000):  # the first 2000 delivered
        (d,) = store.claim_deliveries(now, 30.0, 10)
        store.settle_delivery(d, Attempt(d.attempt, now, 0.0, 204, None), True, None)
    (head,) = store.claim_deliveries(now, 30.0, 10)
    store.settle_delivery(head, Attempt(1, now, 0.0, 500, "HTTP 500"), False, now + 1.0)
    t0 = time.perf_counter()
    assert store.claim_deliveries(now, 30.0, 10) == []  # the head waits; nothing else goes
    (again,) = store.claim_deliveries(now + 1.0, 30.0, 10)
    ms = (time.perf_counter() - t0) / 2 * 1e3
    print(f"claim with 1000 pending behind 2000 delivered: {ms:.1f} ms")
    assert again.key == head.key
    store.close()
