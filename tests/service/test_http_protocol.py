"""Each answer's head and body in one write (service/http_protocol.py), on a real uvicorn
server with uvloop: what reaches the connection's transport, and what a client sees of
answers that stream or wait between their head and body."""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
import uvicorn

from dcmonitor.service.http_protocol import HeadAndBodyProtocol
from serving import free_port

#: Every write that reached a connection's real transport, in order.
WRITES: list[bytes] = []


class _Recording:
    def __init__(self, real: asyncio.Transport) -> None:
        self._real = real

    def write(self, data: bytes) -> None:
        WRITES.append(bytes(data))
        self._real.write(data)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._real, name)


class RecordingProtocol(HeadAndBodyProtocol):
    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(_Recording(transport))  # type: ignore[arg-type]


async def app(scope: dict[str, Any], receive: Any, send: Any) -> None:
    if scope["type"] == "lifespan":
        while (await receive())["type"] != "lifespan.shutdown":
            await send({"type": "lifespan.startup.complete"})
        await send({"type": "lifespan.shutdown.complete"})
        return
    if scope["type"] == "websocket":
        await receive()
        await send({"type": "websocket.accept"})
        msg = await receive()
        await send({"type": "websocket.send", "text": "echo " + msg["text"]})
        await send({"type": "websocket.close"})
        return
    while (await receive()).get("more_body"):
        pass
    path = scope["path"]
    if path == "/json":
        body = b'{"ok":true}'
        await send({"type": "http.response.start", "status": 200,
                    "headers": [(b"content-length", str(len(body)).encode())]})  # fmt: skip
        await send({"type": "http.response.body", "body": body})
    elif path == "/late":  # the body 1 s after the head
        await send({"type": "http.response.start", "status": 200,
                    "headers": [(b"content-length", b"4")]})  # fmt: skip
        await asyncio.sleep(1.0)
        await send({"type": "http.response.body", "body": b"late"})
    elif path == "/stream":  # chunked, 0.5 s apart
        await send({"type": "http.response.start", "status": 200, "headers": []})
        for k in range(3):
            await send({"type": "http.response.body", "body": b"chunk%d" % k, "more_body": True})
            await asyncio.sleep(0.5)
        await send({"type": "http.response.body", "body": b""})


@pytest.fixture(scope="module")
def server() -> Iterator[int]:
    port = free_port()
    config = uvicorn.Config(app, host="127.0.0.1", port=port, loop="uvloop",
                            http=RecordingProtocol, log_level="warning")  # fmt: skip
    srv = uvicorn.Server(config)
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not srv.started:
        assert time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.02)
    yield port
    srv.should_exit = True
    thread.join(10)


def _request(sock: socket.socket, path: str) -> None:
    sock.sendall(f"GET {path} HTTP/1.1\r\nhost: x\r\n\r\n".encode())


def _read_until(sock: socket.socket, marker: bytes, timeout_s: float) -> tuple[bytes, float]:
    """What the server sent up to and including ``marker``, and when it was complete
    (monotonic s)."""
    sock.settimeout(timeout_s)
    got = b""
    while marker not in got:
        chunk = sock.recv(65536)
        assert chunk, f"connection closed before {marker!r}: {got!r}"
        got += chunk
    return got, time.monotonic()


def test_a_json_answer_leaves_in_one_write_on_a_kept_alive_connection(server: int) -> None:
    with socket.create_connection(("127.0.0.1", server)) as sock:
        for _ in range(3):
            WRITES.clear()
            _request(sock, "/json")
            got, _ = _read_until(sock, b'{"ok":true}', 5)
            assert got.startswith(b"HTTP/1.1 200 OK\r\n")
            assert WRITES == [got], "head and body in one write"


def test_a_head_whose_body_waits_is_sent_at_once(server: int) -> None:
    with socket.create_connection(("127.0.0.1", server)) as sock:
        t0 = time.monotonic()
        _request(sock, "/late")
        head, t_head = _read_until(sock, b"\r\n\r\n", 5)
        assert head.startswith(b"HTTP/1.1 200 OK\r\n")
        assert t_head - t0 < 0.5, "the head came only with its body"
        body, t_body = _read_until(sock, b"late", 5)
        assert t_body - t0 >= 0.9
        # The next answer on the same connection is not held behind anything.
        WRITES.clear()
        _request(sock, "/json")
        got, _ = _read_until(sock, b'{"ok":true}', 5)
        assert WRITES == [got]


def test_a_streamed_answer_arrives_chunk_by_chunk(server: int) -> None:
    with socket.create_connection(("127.0.0.1", server)) as sock:
        t0 = time.monotonic()
        _request(sock, "/stream")
        first, t_first = _read_until(sock, b"chunk0", 5)
        assert b"transfer-encoding: chunked" in first
        assert t_first - t0 < 0.4
        _, t_second = _read_until(sock, b"chunk1", 5)
        assert 0.3 < t_second - t_first < 1.5
        _, t_end = _read_until(sock, b"0\r\n\r\n", 5)
        assert t_end - t0 >= 1.3


def test_a_websocket_upgrade_still_works(server: int) -> None:
    from websockets.sync.client import connect

    with connect(f"ws://127.0.0.1:{server}/ws") as ws:
        ws.send("hi")
        assert ws.recv(timeout=5) == "echo hi"
