"""MQTT ingest: gateways publish the same batch JSON to ``dcmonitor/<drive>/samples``.

The same rules as HTTP and WebSocket ingest apply:
- the same validation;
- the same idempotency (a redelivered or retried batch is a duplicate);
- the same tokens. The gateway's token rides as the MQTT 5 user property
  ``authorization: Bearer <token>``, and the broker's own credentials and ACLs per
  gateway come first.

Each batch is answered on ``dcmonitor/<drive>/acks`` with
``{"seq", "accepted", "duplicate"}`` or ``{"seq", "error", "status"}``.

The network thread only hands each message to the service's event loop, where it is
checked, applied and committed like an HTTP batch, many at once (batches of one drive
in the order they arrived, by the drive's lock). The QoS 1 PUBACK is sent by hand
(paho's manual acks) once the batch is committed or refused; a batch that could not be
stored (503, 500) is answered but not acknowledged, and the broker delivers it again
after a reconnect. So a batch the broker counts as delivered is durable. The broker
sends at most ``RECEIVE_MAXIMUM`` unacknowledged batches at a time, which bounds what
waits in memory. A persistent
session (a fixed client id, ``clean_start`` off) makes the broker redeliver what the
service had not yet acknowledged when it stopped.
"""

from __future__ import annotations

import asyncio
import json
import logging
from typing import Any
from urllib.parse import unquote, urlsplit

import paho.mqtt.client as mqtt
from paho.mqtt.enums import CallbackAPIVersion
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties
from pydantic import ValidationError

from dcmonitor.service.auth import Authenticator, AuthError, RateLimited, RateLimiter, bearer
from dcmonitor.service.batch import parse_one
from dcmonitor.service.ingest import Ingestor
from dcmonitor.service.refusals import refusal
from dcmonitor.service.schemas import field_errors

log = logging.getLogger("dcmonitor.mqtt")
#: Unacknowledged batches the broker may send at once (MQTT 5 Receive Maximum).
RECEIVE_MAXIMUM = 1000


def topic_drive(pattern: str, topic: str) -> str | None:
    """The drive id at the pattern's ``+`` level of ``topic``; None if it does not match.

    >>> topic_drive("dcmonitor/+/samples", "dcmonitor/mill-1/samples")
    'mill-1'
    >>> topic_drive("dcmonitor/+/samples", "dcmonitor/mill-1/acks") is None
    True
    """
    p, t = pattern.split("/"), topic.split("/")
    if len(p) != len(t) or p.count("+") != 1:
        return None
    drive = None
    for a, b in zip(p, t, strict=True):
        if a == "+":
            drive = b
        elif a != b:
            return None
    return drive or None


class MqttIngest:
    def __init__(
        self, url: str, pattern: str, ingestor: Ingestor, auth: Authenticator,
        loop: asyncio.AbstractEventLoop, client_id: str = "dcmonitor-ingest",
        limiter: RateLimiter | None = None,
    ) -> None:  # fmt: skip
        u = urlsplit(url)
        if u.scheme not in ("mqtt", "mqtts") or not u.hostname:
            raise ValueError(f"mqtt_url: expected mqtt://[user:password@]host[:port] ({url})")
        if pattern.count("+") != 1:
            raise ValueError(f"mqtt_topic: needs exactly one '+' for the drive id ({pattern})")
        self.pattern, self.ingestor, self.auth, self.loop = pattern, ingestor, auth, loop
        self.limiter = limiter
        self.client = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=client_id,
                                  protocol=mqtt.MQTTv5, manual_ack=True)  # fmt: skip
        if u.username:
            self.client.username_pw_set(unquote(u.username), unquote(u.password or ""))
        if u.scheme == "mqtts":
            self.client.tls_set()
        self.client.on_connect = self._on_connect
        self.client.on_message = self._on_message
        self._host, self._port = u.hostname, u.port or (8883 if u.scheme == "mqtts" else 1883)

    def start(self) -> None:
        props = Properties(PacketTypes.CONNECT)  # type: ignore[no-untyped-call]
        props.SessionExpiryInterval = 24 * 3600  # keep the subscription while we are down
        props.ReceiveMaximum = RECEIVE_MAXIMUM
        self.client.connect(self._host, self._port, clean_start=False, properties=props)
        self.client.loop_start()

    def stop(self) -> None:
        """Call off the event loop (``to_thread``). What is not acknowledged yet, the
        broker delivers again later (a duplicate, if it was committed meanwhile)."""
        self.client.disconnect()
        self.client.loop_stop()

    def _on_connect(self, client: mqtt.Client, _: Any, __: Any, reason: Any, ___: Any) -> None:
        if reason.is_failure:
            log.error("mqtt: broker refused the connection: %s", reason)
            return
        client.subscribe(self.pattern, qos=1)
        log.info("mqtt: subscribed to %s", self.pattern)

    def _on_message(self, client: mqtt.Client, _: Any, msg: mqtt.MQTTMessage) -> None:
        """On paho's network thread: hand the message to the event loop, nothing more."""
        drive_id = topic_drive(self.pattern, msg.topic)
        if drive_id is None:
            client.ack(msg.mid, msg.qos)
            return
        asyncio.run_coroutine_threadsafe(self._apply(drive_id, msg), self.loop)

    async def _apply(self, drive_id: str, msg: mqtt.MQTTMessage) -> None:
        """On the event loop: answer the batch on the drive's acks topic, then acknowledge
        the message to the broker."""
        # Always the drive's own acks topic: a response topic chosen by the publisher could
        # make the service publish wherever its broker account may write.
        reply_to = self.pattern.replace("+", drive_id).rsplit("/", 1)[0] + "/acks"
        try:
            answer = await self._handle(drive_id, msg.payload, getattr(msg, "properties", None))
        except Exception as e:  # never let one message stop the others
            log.exception("mqtt: batch for %s failed", drive_id)
            answer = {"seq": None, "error": f"internal error: {type(e).__name__}", "status": 500}
        self.client.publish(reply_to, json.dumps(answer), qos=1)
        if answer.get("status") not in (500, 503):  # not stored: the broker keeps it
            self.client.ack(msg.mid, msg.qos)

    async def _handle(self, drive_id: str, payload: bytes | bytearray,
                      props: Any) -> dict[str, Any]:  # fmt: skip
        seq = None
        try:
            users = dict(getattr(props, "UserProperty", None) or [])
            principal = self.auth.authenticate(bearer(users.get("authorization")))
            if self.limiter is not None:
                self.limiter.check(principal.key)
            principal.require_samples(drive_id)
            batch = parse_one(payload)
            seq = batch.seq
            ack = await self.ingestor.ingest(drive_id, batch, transport="mqtt")
            return {"seq": ack.seq, "accepted": ack.accepted, "duplicate": ack.duplicate}
        except AuthError as e:
            return {"seq": seq, "error": e.detail, "status": e.status}
        except RateLimited as e:
            return {"seq": seq, "error": str(e), "status": 429}
        except ValidationError as e:
            self.ingestor.count_rejected("invalid")
            return {"seq": seq, "error": "invalid batch", "status": 422,
                    "detail": field_errors(e)}  # fmt: skip
        except Exception as e:
            refused = refusal(e)
            if refused is None:
                raise
            return {"seq": seq, "error": refused[1], "status": refused[0]}
