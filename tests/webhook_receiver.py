"""A webhook receiver for the tests: a real HTTP server on a free port whose answers the
test chooses (fail, ok, hang), keeping every request it was sent."""

from __future__ import annotations

import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from serving import free_port


class Receiver:
    """A webhook receiver on a free port: ``mode`` is fail (HTTP 500), ok (204) or hang
    (no answer until :meth:`release`). Keeps every request it was sent."""

    def __init__(self, port: int | None = None) -> None:
        self.mode = "ok"
        self.requests: list[tuple[dict[str, str], bytes, float]] = []
        self.hanging = 0  # requests held now
        self.hung = 0  # requests held so far
        #: In "ok" mode, refuse (HTTP 500) this many first attempts of each delivery.
        self.fail_attempts = 0
        #: Answer this late, s (a slow receiver).
        self.delay_s = 0.0
        self._release = threading.Event()
        receiver = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:  # noqa: N802 (the stdlib's name)
                body = self.rfile.read(int(self.headers["content-length"]))
                receiver.requests.append(({k.lower(): v for k, v in self.headers.items()}, body,
                                          time.time()))  # fmt: skip
                if receiver.mode == "hang":
                    receiver.hanging += 1
                    receiver.hung += 1
                    receiver._release.wait(60)
                    receiver.hanging -= 1
                    return  # the connection closes without an answer
                key = self.headers.get("idempotency-key")
                tries = sum(h.get("idempotency-key") == key for h, _, _ in receiver.requests)
                failing = receiver.mode == "fail" or tries <= receiver.fail_attempts
                time.sleep(receiver.delay_s)
                self.send_response(500 if failing else 204)
                self.end_headers()

            def log_message(self, *args: Any) -> None:
                pass

        self.port = port or free_port()
        self.server = ThreadingHTTPServer(("127.0.0.1", self.port), Handler)
        self.server.daemon_threads = True
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/hooks/dcmonitor"

    def release(self) -> None:
        self._release.set()

    def close(self) -> None:
        self.release()
        self.server.shutdown()
        self.server.server_close()

    def by_key(self) -> dict[str, list[bytes]]:
        out: dict[str, list[bytes]] = {}
        for headers, body, _ in self.requests:
            out.setdefault(headers["idempotency-key"], []).append(body)
        return out
