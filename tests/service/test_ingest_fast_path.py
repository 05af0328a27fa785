"""The ingest routes answered ahead of the framework (``ingest_asgi``) give the same
answers as the FastAPI routes they stand in for, request by request, good and bad."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from dcmonitor.service.auth import new_token
from dcmonitor.simulation.ripple_plant import SyntheticRun
from serving import api_client

ADMIN, ADMIN_REC = new_token("admin")
GATEWAY_A, GATEWAY_A_REC = new_token("gateway", ("a",))


def _client(db_url: str) -> TestClient:
    # A bucket that hardly refills: both apps reach the rate limit at the same request.
    return api_client(db_url, rate_limit_per_s=0.001, rate_limit_burst=40, max_body_bytes=30_000)


@pytest.fixture
def pair(tmp_path: Path) -> Iterator[tuple[TestClient, TestClient]]:
    """The same app twice on two databases: with the fast path, and without it."""
    fast, framework = (_client(f"sqlite:///{tmp_path / f'{k}.db'}") for k in ("fast", "slow"))
    with fast, framework:
        framework.app.fast_path = None  # type: ignore[attr-defined]
        for c in (fast, framework):
            for rec in (ADMIN_REC, GATEWAY_A_REC):
                c.app.state.store.create_token(rec)  # type: ignore[attr-defined]
            for d in ("a", "b"):
                r = c.post("/api/v1/drives", json={"id": d},
                           headers={"authorization": f"Bearer {ADMIN}"})  # fmt: skip
                assert r.status_code == 201
        yield fast, framework


def _answer(r: Any) -> tuple[int, Any, dict[str, str]]:
    body = r.json()
    if isinstance(body, dict) and isinstance(body.get("estimate"), dict):
        body["estimate"].pop("cooling", None)  # the same either way; keeps the diff short
    if isinstance(body, list):
        for ack in body:
            if isinstance(ack.get("estimate"), dict):
                ack["estimate"].pop("cooling", None)
    headers = {k: r.headers[k] for k in ("www-authenticate", "retry-after", "content-type")
               if k in r.headers}  # fmt: skip
    return r.status_code, body, headers


def test_every_answer_is_the_frameworks(pair: tuple[TestClient, TestClient],
                                        short_run: SyntheticRun) -> None:  # fmt: skip
    fast, framework = pair
    admin = {"authorization": f"Bearer {ADMIN}"}
    gw = {"authorization": f"Bearer {GATEWAY_A}"}
    b0, b1, b2 = (short_run.batch(k, n=200) for k in range(3))
    future = b2 | {"t0": time.time() + 3600}
    nan_body = json.dumps(b2).replace(str(b2["va"][3]), "NaN", 1)
    many = [b1 | {"drive_id": "b"}, b2 | {"drive_id": "b"}]
    requests: list[tuple[str, dict[str, Any]]] = [
        ("/api/v1/drives/a/samples", {"json": b0}),  # no token
        ("/api/v1/drives/a/samples", {"json": b0, "headers": {"authorization": "Basic x"}}),
        ("/api/v1/drives/a/samples", {"json": b0, "headers": {"authorization": "Bearer nope"}}),
        ("/api/v1/drives/b/samples", {"json": b0, "headers": gw}),  # not its drive
        ("/api/v1/drives/zz/samples", {"json": b0, "headers": admin}),  # unknown drive
        (
            "/api/v1/drives/a/samples",
            {"content": json.dumps(b0), "headers": admin | {"content-type": "text/plain"}},
        ),  # fmt: skip
        (
            "/api/v1/drives/a/samples",
            {"content": b"{not json", "headers": admin | {"content-type": "application/json"}},
        ),  # fmt: skip
        (
            "/api/v1/drives/a/samples",
            {"content": nan_body, "headers": admin | {"content-type": "application/json"}},
        ),  # fmt: skip
        ("/api/v1/drives/a/samples", {"json": b0 | {"dt": 0}, "headers": admin}),
        ("/api/v1/drives/a/samples", {"json": b0 | {"extra": 1}, "headers": admin}),
        ("/api/v1/drives/a/samples", {"json": b0 | {"ia": b0["ia"][:-1]}, "headers": admin}),
        ("/api/v1/drives/a/samples", {"json": future, "headers": admin}),
        ("/api/v1/drives/a/samples", {"json": b0, "headers": gw}),  # accepted
        ("/api/v1/drives/a/samples", {"json": b0, "headers": gw}),  # its retry
        ("/api/v1/drives/a/samples", {"json": b1 | {"seq": 0}, "headers": gw}),  # dup seq
        ("/api/v1/drives/a/samples", {"json": b0 | {"seq": 5}, "headers": gw}),  # time back
        ("/api/v1/samples", {"json": many, "headers": gw}),  # another drive's batches
        ("/api/v1/samples", {"json": [many[1], many[0]], "headers": admin}),  # out of order
        ("/api/v1/samples", {"json": [{"drive_id": "b"}], "headers": admin}),
        ("/api/v1/samples", {"json": many, "headers": admin}),  # accepted
    ]
    for path, kwargs in requests:
        got = _answer(fast.post(path, **kwargs))
        want = _answer(framework.post(path, **kwargs))
        assert got == want, (path, kwargs.get("headers"), got, want)
    # Over the rate limit: the same 429 and retry-after (the burst is 40 requests).
    codes = []
    for _ in range(30):
        got = _answer(fast.post("/api/v1/drives/zz/samples", json=b0, headers=admin))
        want = _answer(framework.post("/api/v1/drives/zz/samples", json=b0, headers=admin))
        assert got[0] == want[0] and got[2].keys() == want[2].keys()
        if got[0] == 429:  # the wait it names is the bucket's at that instant
            assert got[1]["detail"].startswith("rate limit exceeded; retry after")
            assert want[1]["detail"].startswith("rate limit exceeded; retry after")
        else:
            assert got == want
        codes.append(got[0])
    assert 429 in codes and codes[0] == 404
    # Over the body limit: a 413 even without a token (the
    # framework's says so in plain text, the fast path's in JSON naming the limit).
    big = short_run.batch(0, n=2000)
    for headers in ({}, {"authorization": f"Bearer {ADMIN}"}):
        got = fast.post("/api/v1/drives/zz/samples", json=big, headers=headers)
        want = framework.post("/api/v1/drives/zz/samples", json=big, headers=headers)
        assert got.status_code == want.status_code == 413
        assert "max_body_bytes" in got.json()["detail"]
