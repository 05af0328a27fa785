"""How a webhook delivery is signed and how long a failed one waits (pure).

Each request carries ``X-Dcmonitor-Signature: t=<unix s>,v1=<hex>``, where ``v1``
is HMAC-SHA256 under the webhook's secret of ``"<t>.<body>"``: a receiver checks it
with :func:`verify`, and refuses a ``t`` too far from its own clock (a replayed
request). ``Idempotency-Key`` is the same on every attempt of one delivery.
"""

from __future__ import annotations

import hashlib
import hmac
import random
import secrets

SIGNATURE_HEADER = "X-Dcmonitor-Signature"
#: A signature older (or newer) than this is refused by :func:`verify`, s.
TOLERANCE_S = 300.0


def new_secret() -> str:
    """A webhook secret: 256 random bits."""
    return "whsec_" + secrets.token_urlsafe(32)


def signature(secret: str, t: int, body: bytes) -> str:
    """The ``X-Dcmonitor-Signature`` value for ``body`` sent at ``t`` (unix s)."""
    mac = hmac.new(secret.encode(), f"{t}.".encode() + body, hashlib.sha256).hexdigest()
    return f"t={t},v1={mac}"


def verify(secret: str, header: str, body: bytes, now: float,
           tolerance_s: float = TOLERANCE_S) -> bool:  # fmt: skip
    """Whether ``header`` signs ``body`` under ``secret``, within ``tolerance_s`` of ``now``
    (unix s): what a receiver runs."""
    try:
        parts = dict(p.split("=", 1) for p in header.split(","))
        t = int(parts["t"])
    except (KeyError, ValueError):
        return False
    if abs(now - t) > tolerance_s:
        return False
    return hmac.compare_digest(signature(secret, t, body), f"t={t},v1={parts.get('v1', '')}")


def retry_delay_s(attempt: int, base_s: float, max_s: float,
                  rng: random.Random | None = None) -> float:  # fmt: skip
    """How long to wait after failed attempt ``attempt`` (1, 2, ...), s: doubling from
    ``base_s`` up to ``max_s``, plus up to 20 % of jitter so that many deliveries failing
    together do not retry together."""
    delay = min(max_s, base_s * 2.0 ** min(attempt - 1, 60))
    return delay * (1.0 + 0.2 * (rng or random).random())
