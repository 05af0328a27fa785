"""Bearer tokens with roles, and a per-token rate limit. Pure: the store is passed in.

- ``admin``: everything, including drive configuration;
- ``gateway``: writes samples for the drives it is bound to, and reads those drives;
- ``viewer``: reads everything, and acknowledges alarms.

A token is ``dcm_<id>_<secret>``; only its SHA-256 is stored, so a copy of the
database gives no usable token. The secret has 256 bits, so a fast hash is the
right one (there is nothing to brute-force as with a password).
"""

from __future__ import annotations

import hashlib
import hmac
import math
import secrets
import time
from dataclasses import dataclass, field

from dcmonitor.service.store import Store, TokenRecord

ROLES = ("admin", "gateway", "viewer")
#: A validated token is trusted this long before the store is asked again (a revocation
#: takes effect within it), s.
CACHE_S = 1.0


class AuthError(Exception):
    """401 (no or unknown token) or 403 (a token without the right)."""

    def __init__(self, status: int, detail: str) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail


class RateLimited(Exception):
    def __init__(self, retry_after_s: float) -> None:
        super().__init__(f"rate limit exceeded; retry after {retry_after_s:.1f} s")
        self.retry_after_s = retry_after_s


@dataclass(frozen=True)
class Principal:
    """Who is asking: a token's id and rights, or anonymous (read-only, when switched on)."""

    token_id: str | None
    role: str  # one of ROLES, or "anonymous"
    drives: frozenset[str] = frozenset()

    @property
    def key(self) -> str:
        return self.token_id or "anonymous"

    def can_read(self, drive_id: str | None = None) -> bool:
        if self.role == "gateway":
            return drive_id is not None and drive_id in self.drives
        return True  # admin, viewer, anonymous read

    def require_read(self, drive_id: str | None = None) -> None:
        if not self.can_read(drive_id):
            what = f"drive '{drive_id}'" if drive_id else "the fleet"
            raise AuthError(403, f"token {self.token_id}: role {self.role} may not read {what}")

    def require_samples(self, drive_id: str) -> None:
        if self.role == "admin" or (self.role == "gateway" and drive_id in self.drives):
            return
        raise AuthError(403, f"token {self.key}: role {self.role} may not write samples of "
                             f"drive '{drive_id}'")  # fmt: skip

    def require_role(self, *roles: str) -> None:
        if self.role not in roles:
            raise AuthError(403, f"token {self.key}: role {self.role} may not do this "
                                 f"(needs {' or '.join(roles)})")  # fmt: skip


def digest(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def new_token(role: str, drives: tuple[str, ...] = (), label: str = "",
              now: float | None = None) -> tuple[str, TokenRecord]:  # fmt: skip
    """A new token's text (shown once) and the record to store."""
    if role not in ROLES:
        raise ValueError(f"role: {role!r} is not one of {', '.join(ROLES)}")
    if role == "gateway" and not drives:
        raise ValueError("drive: a gateway token needs at least one drive")
    if role != "gateway" and drives:
        raise ValueError(f"drive: only gateway tokens are bound to drives, not {role}")
    token_id = secrets.token_hex(4)
    token = f"dcm_{token_id}_{secrets.token_urlsafe(32)}"
    now = time.time() if now is None else now
    return token, TokenRecord(token_id, digest(token), role, tuple(drives), label, now, None)


def bearer(header: str | None) -> str | None:
    """The token of an ``Authorization: Bearer ...`` header (None without one)."""
    if not header:
        return None
    scheme, _, value = header.partition(" ")
    if scheme.lower() != "bearer" or not value.strip():
        raise AuthError(401, "authorization: expected 'Bearer <token>'")
    return value.strip()


@dataclass
class Authenticator:
    store: Store
    anonymous_read: bool = False
    _cache: dict[str, tuple[float, Principal]] = field(default_factory=dict)

    def authenticate(self, token: str | None, now: float | None = None) -> Principal:
        if token is None:
            if self.anonymous_read:
                return Principal(None, "anonymous")
            raise AuthError(401, "authorization: a bearer token is required")
        now = time.monotonic() if now is None else now
        d = digest(token)
        hit = self._cache.get(d)
        if hit is not None and now - hit[0] < CACHE_S:
            return hit[1]
        rec = self.store.token_by_digest(d)
        if rec is None or rec.revoked_at is not None or not hmac.compare_digest(rec.digest, d):
            self._cache.pop(d, None)
            raise AuthError(401, "authorization: unknown or revoked token")
        p = Principal(rec.id, rec.role, frozenset(rec.drives))
        if len(self._cache) > 10_000:
            self._cache.clear()
        self._cache[d] = (now, p)
        return p


@dataclass
class RateLimiter:
    """Token bucket per key: ``rate_per_s`` sustained, bursts up to ``burst`` requests."""

    rate_per_s: float
    burst: float
    _buckets: dict[str, tuple[float, float]] = field(default_factory=dict)  # key -> (level, t)

    def check(self, key: str, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        level, t = self._buckets.get(key, (self.burst, now))
        level = min(self.burst, level + (now - t) * self.rate_per_s)
        if level < 1.0:
            self._buckets[key] = (level, now)
            raise RateLimited(math.ceil(10 * (1.0 - level) / self.rate_per_s) / 10)
        self._buckets[key] = (level - 1.0, now)


def admit(auth: Authenticator, limiter: RateLimiter, token: str | None,
          host: str | None) -> Principal:  # fmt: skip
    """Authenticate ``token`` (None: none given) and charge its rate limit (an anonymous
    reader's by the client's ``host``)."""
    p = auth.authenticate(token)
    limiter.check(p.key if p.token_id else f"anonymous:{host or '?'}")
    return p
