"""uvicorn's httptools protocol, with each response's head and body sent in one write.

uvicorn writes a response's status line and headers when the app sends
``http.response.start``, and its body when the app sends ``http.response.body``: two
``send`` system calls and two TCP segments for every ack, where the client needs one.
On loopback, and on any network the segment costs the sender's kernel its whole path,
so the ingest path paid twice for its answer (under wrk on this box, the two writes
were 9 % of the service's samples in a py-spy profile, the head's alone 6.6 %).

Here the head is held until the body comes. The app's ``send`` of the start does not
suspend, so an app that sends its body at once (every JSON answer) has both leave
together; the loop's next turn sends a head still held, so a streamed answer, or one
that awaits something between start and body, reaches the client as soon as before.
"""

from __future__ import annotations

import asyncio
from typing import Any

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol, RequestResponseCycle


class _HeadHeld:
    """The transport as one response cycle sees it: the head's write held until the
    next write or the loop's next turn; everything else is the connection's transport."""

    __slots__ = ("_cycle", "_held", "_loop", "_real", "_seen")

    def __init__(self, real: asyncio.Transport, cycle: RequestResponseCycle,
                 loop: asyncio.AbstractEventLoop) -> None:  # fmt: skip
        self._real, self._cycle, self._loop = real, cycle, loop
        self._held: bytes | None = None
        self._seen = False

    def write(self, data: bytes) -> None:
        held = self._held
        if held is not None:
            self._held = None
            self._real.write(held + data)
        elif not self._seen and self._cycle.response_started:
            # The first write after the start is the head (a "100 Continue" is written
            # before it, while the response has not started).
            self._seen = True
            self._held = data
            self._loop.call_soon(self.flush)
        else:
            self._real.write(data)

    def flush(self) -> None:
        held = self._held
        if held is not None:
            self._held = None
            if not self._cycle.disconnected and not self._real.is_closing():
                self._real.write(held)  # (gone: nobody to tell, as uvicorn's own writes)

    def close(self) -> None:
        self.flush()
        self._real.close()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._real, name)


class HeadAndBodyProtocol(HttpToolsProtocol):
    """:class:`HttpToolsProtocol` whose responses leave in one write where they can."""

    def on_headers_complete(self) -> None:
        before = self.cycle
        super().on_headers_complete()
        cycle = self.cycle
        if cycle is not before:  # a request (an upgrade to a WebSocket makes no cycle)
            cycle.transport = _HeadHeld(self.transport, cycle, self.loop)  # type: ignore[assignment]
