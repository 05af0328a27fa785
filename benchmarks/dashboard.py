"""The fleet page at 200 drives: the browser's update loop time per second.

Starts `dcmonitor serve`, creates 200 drives and feeds each a 0.5 s batch
(500 samples at 1 kHz) every 0.5 s in real time. Meanwhile Debian's Chromium
keeps the fleet page open, and the page's own counters are read. Those
counters are the time spent taking in live messages and re-rendering the
table, measured with ``performance.now()``. They are reported as ms per
second of wall time, with the live messages received and the longest single
render.
"""

from __future__ import annotations

import asyncio
import tempfile
import threading
import time
from pathlib import Path
from urllib.parse import urlsplit

import httpx2 as httpx
import uvloop
from playwright.sync_api import sync_playwright

from benchmarks.ingest import Server
from benchmarks.loadgen import batch, payload

N_DRIVES = 200
PERIOD_S = 0.5
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]


async def _feed(url: str, drives: list[str], stop: threading.Event, token: str,
                conns: int = 8) -> None:  # fmt: skip
    va, ia = payload(int(PERIOD_S * 1000))
    u = urlsplit(url)
    t_start = time.time()

    async def one(mine: list[str]) -> None:
        reader, writer = await asyncio.open_connection(u.hostname, u.port)
        k = 0
        while not stop.is_set():
            t0 = t_start + k * PERIOD_S + 0.001
            for d in mine:
                body = batch(k, va, ia, t0=t0)
                writer.write((f"POST /api/v1/drives/{d}/samples HTTP/1.1\r\nhost: {u.netloc}\r\n"
                              f"authorization: Bearer {token}\r\n"
                              "content-type: application/json\r\n"
                              f"content-length: {len(body)}\r\n\r\n").encode() + body)  # fmt: skip
                head = await reader.readuntil(b"\r\n\r\n")
                length = next(int(line[15:]) for line in head.split(b"\r\n")
                              if line[:15].lower() == b"content-length:")  # fmt: skip
                await reader.readexactly(length)
            k += 1
            await asyncio.sleep(max(0.0, t_start + k * PERIOD_S - time.time()))
        writer.close()

    await asyncio.gather(*(one(drives[j::conns]) for j in range(conns)))


def main(warmup_s: float = 10.0, seconds: float = 20.0) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        server = Server(Path(tmp) / "dashboard.db")
        stop = threading.Event()
        feeder = threading.Thread()
        try:
            drives = [f"drive-{k:03d}" for k in range(N_DRIVES)]
            with httpx.Client(base_url=server.url, headers=server.headers) as c:
                for d in drives:
                    assert c.post("/api/v1/drives", json={"id": d}).status_code == 201
            feeder = threading.Thread(
                target=lambda: uvloop.run(_feed(server.url, drives, stop, server.token))
            )
            feeder.start()
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path="/usr/bin/chromium",
                                            args=CHROMIUM_ARGS)  # fmt: skip
                page = browser.new_page(viewport={"width": 1400, "height": 900})
                page.add_init_script(f"sessionStorage.setItem('dcmonitor.token', '{server.token}')")
                page.goto(server.url + "/")
                page.wait_for_function(
                    f"document.querySelectorAll('#fleet tbody tr').length === {N_DRIVES}",
                    timeout=60_000,
                )
                time.sleep(warmup_s)
                read = "({...window.__dcmonitorFleetStats})"
                a, t_a = page.evaluate(read), time.monotonic()
                time.sleep(seconds)
                b, t_b = page.evaluate(read), time.monotonic()
                browser.close()
        finally:
            stop.set()
            if feeder.is_alive():  # its last batches answered before the server goes
                feeder.join(timeout=30)
            server.stop()
    wall = t_b - t_a
    busy = (b["updateMs"] - a["updateMs"]) / wall
    print(f"{'fleet page, ' + str(N_DRIVES) + ' drives, 2 batches/s each':55s} {'value':>12s}")
    print(f"  {'update loop (live messages + table render), ms/s':53s} {busy:12.1f}")
    print(f"  {'renders per s':53s} {(b['renders'] - a['renders']) / wall:12.1f}")
    print(f"  {'live messages per s':53s} {(b['messages'] - a['messages']) / wall:12.1f}")
    print(f"  {'estimates per s':53s} {(b['estimates'] - a['estimates']) / wall:12.1f}")
    print(f"  {'longest render, ms':53s} {b['maxRenderMs']:12.1f}")


if __name__ == "__main__":
    main()
