"""Load generator for the ingest benchmark, run in its own process (``python -m``).

Deliberately cheap per request, so that the figure is the server's: raw HTTP/1.1
keep-alive on asyncio streams with the body assembled from pre-encoded sample
arrays, or the websockets asyncio client. Each of ``conns`` connections sends
the next 1 s batch of its drives as soon as the previous one is acknowledged.
Prints one JSON object: batches, samples/s, p99 ack latency (ms), wall time (s).

    python -m benchmarks.loadgen URL TRANSPORT DRIVE_IDS_CSV SECONDS CONNS [PER_REQUEST]

TRANSPORT is ``http`` (one drive per request), ``binary`` (the same, binary bodies),
``gateway`` (``PER_REQUEST`` drives'
batches in one ``POST /api/v1/samples``) or ``ws``. The token is ``DCMONITOR_TOKEN``'s.
"""

from __future__ import annotations

import asyncio
import json
import os
import sys
import time
from urllib.parse import urlsplit

import numpy as np
import uvloop
from websockets.asyncio.client import connect

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.service.batch import BINARY_MEDIA_TYPE, Batch, encode_binary
from dcmonitor.simulation.ripple_plant import RECENT_EPOCH_S, synthetic_run

BATCH = 1000  # samples per batch: 1 s at 1 kHz
#: The token to write with (an admin's or a gateway's), from the environment.
TOKEN = os.environ.get("DCMONITOR_TOKEN", "")
HEADERS = {"authorization": f"Bearer {TOKEN}"} if TOKEN else {}
AUTH = f"authorization: Bearer {TOKEN}\r\n" if TOKEN else ""
T_BASE = RECENT_EPOCH_S  # a day ago: inside retention, never from the future


def payload(n: int = BATCH) -> tuple[bytes, bytes]:
    """Pre-encoded ``va`` and ``ia`` arrays (V, A): ``n`` samples at 1 kHz of a drive
    in steady state (the last ``n`` of a run of ``n`` ms plus 2 s from rest)."""
    run = synthetic_run(MotorParameters(), n / 1000.0 + 2.0, noise_seed=1)
    return (json.dumps(run.va[-n:].round(4).tolist()).encode(),
            json.dumps(run.ia[-n:].round(5).tolist()).encode())  # fmt: skip


def binary_payload(n: int = BATCH) -> tuple[np.ndarray, np.ndarray]:
    """:func:`payload`'s samples as float64 arrays (for the binary batches)."""
    va, ia = payload(n)
    return np.array(json.loads(va)), np.array(json.loads(ia))


def binary_batch(seq: int, va: np.ndarray, ia: np.ndarray) -> bytes:
    """Batch ``seq`` in the binary form (``application/vnd.dcmonitor.batch``)."""
    return encode_binary(Batch(seq, T_BASE + seq + 0.001, 0.001, va, ia))


def batch(seq: int, va: bytes, ia: bytes, drive: str | None = None,
          t0: float | None = None) -> bytes:  # fmt: skip
    """A batch body; by default batch ``seq`` is second ``seq`` after ``T_BASE``."""
    t0 = T_BASE + seq + 0.001 if t0 is None else t0
    head = f'{{"seq":{seq},"t0":{t0:.6f},"dt":0.001,'
    if drive is not None:
        head += f'"drive_id":"{drive}",'
    return head.encode() + b'"va":' + va + b',"ia":' + ia + b"}"


async def _http(url: str, groups: list[list[str]], stop_at: float, lat: list[float],
                seqs: dict[str, int], binary: bool = False) -> None:  # fmt: skip
    va, ia = payload()
    bva, bia = binary_payload()
    u = urlsplit(url)
    reader, writer = await asyncio.open_connection(u.hostname, u.port)
    media = BINARY_MEDIA_TYPE if binary else "application/json"
    try:
        while time.monotonic() < stop_at:
            for group in groups:
                if binary:
                    path = f"/api/v1/drives/{group[0]}/samples"
                    body = binary_batch(seqs[group[0]], bva, bia)
                elif len(group) == 1:
                    path, body = f"/api/v1/drives/{group[0]}/samples", batch(seqs[group[0]], va, ia)
                else:
                    path = "/api/v1/samples"
                    body = b"[" + b",".join(batch(seqs[d], va, ia, d) for d in group) + b"]"
                req = (f"POST {path} HTTP/1.1\r\nhost: {u.netloc}\r\n{AUTH}"
                       f"content-type: {media}\r\n"
                       f"content-length: {len(body)}\r\n\r\n").encode()  # fmt: skip
                t0 = time.perf_counter()
                writer.write(req + body)
                head = await reader.readuntil(b"\r\n\r\n")
                length = 0
                for line in head.split(b"\r\n"):
                    if line[:15].lower() == b"content-length:":
                        length = int(line[15:])
                answer = await reader.readexactly(length)
                lat.append(time.perf_counter() - t0)
                if head[9:12] != b"200":
                    raise RuntimeError(f"{path}: {head[:12]!r} {answer[:300]!r}")
                for d in group:
                    seqs[d] += 1
    finally:
        writer.close()


async def _ws(url: str, drives: list[str], stop_at: float, lat: list[float],
              seqs: dict[str, int]) -> None:  # fmt: skip
    va, ia = payload()
    base = url.replace("http://", "ws://")
    conns = [await connect(f"{base}/api/v1/drives/{d}/stream", max_size=None,
                           additional_headers=HEADERS) for d in drives]  # fmt: skip
    try:
        while time.monotonic() < stop_at:
            for d, ws in zip(drives, conns, strict=True):
                t0 = time.perf_counter()
                await ws.send(batch(seqs[d], va, ia).decode())
                ack = json.loads(await ws.recv())
                lat.append(time.perf_counter() - t0)
                if not ack.get("accepted"):
                    raise RuntimeError(f"{d}: {ack}")
                seqs[d] += 1
    finally:
        for ws in conns:
            await ws.close()


async def run(url: str, transport: str, drives: list[str], seconds: float, conns: int,
              per_request: int = 10) -> dict[str, float]:  # fmt: skip
    seqs = dict.fromkeys(drives, 0)
    lat: list[float] = []
    stop_at = time.monotonic() + seconds
    slices = [drives[k::conns] for k in range(conns)]
    t0 = time.perf_counter()
    if transport == "ws":
        await asyncio.gather(*(_ws(url, s, stop_at, lat, seqs) for s in slices))
    else:
        n = per_request if transport == "gateway" else 1
        await asyncio.gather(*(_http(url, [s[k : k + n] for k in range(0, len(s), n)],
                                     stop_at, lat, seqs, transport == "binary")
                               for s in slices))  # fmt: skip
    wall = time.perf_counter() - t0
    batches = sum(seqs.values())
    return {"batches": batches, "samples_per_s": batches * BATCH / wall,
            "p99_ms": 1000.0 * float(np.percentile(lat, 99)), "wall_s": wall}  # fmt: skip


def main(argv: list[str]) -> None:
    url, transport, ids, seconds, conns = argv[:5]
    per_request = int(argv[5]) if len(argv) > 5 else 10
    result = uvloop.run(run(url, transport, ids.split(","), float(seconds), int(conns),
                            per_request))  # fmt: skip
    print(json.dumps(result))


if __name__ == "__main__":
    main(sys.argv[1:])
