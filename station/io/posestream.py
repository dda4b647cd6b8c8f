"""The robot's pose of every frame, sent as it is measured, to any program that asks.

Two ways to receive it, one message format (any language reads it):

- **UDP** (``station live --udp [HOST:]PORT``): one datagram a frame, for a controller on the
  same network; nothing to connect, nothing waits.
- **WebSocket** (``ws://HOST:PORT/poses`` of ``station live --serve``): one text message a frame
  to every client, with the web view's access rule (this machine only, or the token).

Each message is one UTF-8 JSON object (a "JSON line" without its newline)::

    {"v": 1, "frame": 412, "t_s": 13.733, "seen": true, "x_mm": 812.41, "y_mm": -3.07,
     "heading_rad": 0.0124, "sigma_mm": 0.41, "sigma_heading_rad": 0.0009, "state": "moving",
     "runs": 1, "captured_unix_s": 1766400013.733120, "sent_unix_s": 1766400013.741502}

``t_s`` is the session's clock (the video's); ``captured_unix_s`` when the frame left the
decoder, ``sent_unix_s`` when the message left: their difference is the station's latency.
``sigma_mm`` and ``sigma_heading_rad`` are one pose's stated 1 sigma: a frame's scatter, measured
about the rests so far, with what every pose shares once a run is measured (the lens, the
survey, the marker's height, the floor: :func:`station.app.exports.pose_sigma`); null before
the first rest. A frame without the marker has ``seen`` false and nulls for the pose.
``state`` is "rest", "moving" or "lost"; ``runs`` the runs reported so far. The last message of
a session is ``{"v": 1, "end": true, "runs": N, ...}``.

Sending never waits and never fails the session: a UDP receiver that is not listening costs a
counted error; a WebSocket client too slow to take every message loses the oldest ones (counted,
and said in its next message as ``"skipped": n``), never the station's time.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

from station.errors import StationError

DEFAULT_HOST = "127.0.0.1"   # this machine only, unless told otherwise
VERSION = 1
BACKLOG = 64                 # messages a WebSocket client may fall behind (2 s at 30 fps)


@dataclass(frozen=True)
class UdpTarget:
    """Where the poses go: ``HOST:PORT`` or just ``PORT`` (this machine)."""

    host: str
    port: int

    @classmethod
    def parse(cls, text: str) -> UdpTarget:
        host, _, port = text.rpartition(":")
        try:
            number = int(port)
        except ValueError:
            raise StationError(f"UDP target {text!r}: expected PORT or HOST:PORT (a port, 1 to 65535)") \
                from None
        if not 1 <= number <= 65535:
            raise StationError(f"UDP target {text!r}: the port {number} is not one of 1 to 65535")
        return cls(host.strip("[]") or DEFAULT_HOST, number)


def stamped(data: str) -> str:
    """A message (JSON text ending in ``}``) with the time it leaves, ``sent_unix_s``, added."""
    return f'{data[:-1]},"sent_unix_s":{time.time():.6f}}}'


class UdpPoses:
    """Sends each pose to one UDP target; counts what could not be sent."""

    def __init__(self, target: UdpTarget) -> None:
        self.target = target
        family = socket.AF_INET6 if ":" in target.host else socket.AF_INET
        self._socket = socket.socket(family, socket.SOCK_DGRAM)
        self._socket.setblocking(False)
        self.sent = 0
        self.failed = 0

    def send(self, data: str) -> None:
        try:
            self._socket.sendto(stamped(data).encode(), (self.target.host, self.target.port))
            self.sent += 1
        except OSError:   # nobody listening (ICMP refused), a full buffer, a network gone
            self.failed += 1

    def close(self) -> None:
        self._socket.close()


class Subscription:
    """One WebSocket client's messages, on its event loop: the newest ``BACKLOG``, the oldest let
    go (counted) when it falls behind. Only :class:`PoseFeed` puts; only the client's task gets."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self._queue: deque[str] = deque()
        self._ready = asyncio.Event()
        self.skipped = 0          # messages let go since the last one taken
        self.ended = False        # the session's last message is in

    def offer(self, data: str, *, last: bool = False) -> None:
        """From the measurement's thread: hands ``data`` to the loop, never waits."""
        self._loop.call_soon_threadsafe(self._put, data, last)

    def _put(self, data: str, last: bool = False) -> None:
        self.ended = self.ended or last
        if len(self._queue) >= BACKLOG:
            self._queue.popleft()
            self.skipped += 1
        self._queue.append(data)
        self._ready.set()

    @property
    def empty(self) -> bool:
        return not self._queue

    async def get(self, timeout_s: float) -> str | None:
        """The next message (with ``"skipped": n`` when some were let go before it), or None
        after ``timeout_s`` without one."""
        if not self._queue:
            self._ready.clear()
            try:
                await asyncio.wait_for(self._ready.wait(), timeout_s)
            except TimeoutError:
                return None
        data = self._queue.popleft()
        if self.skipped:
            data, self.skipped = f'{data[:-1]},"skipped":{self.skipped}}}', 0
        return data


class PoseFeed:
    """Every frame's pose to every receiver: the UDP target, if any, and each WebSocket client.

    :meth:`publish` is called on the measurement's thread and costs it one JSON encoding and a
    hand-over per client; it never waits for a receiver."""

    def __init__(self, udp: UdpPoses | None = None) -> None:
        self.udp = udp
        self._lock = threading.Lock()
        self._subscribers: list[Subscription] = []
        self._end: str | None = None   # the last message, once sent

    def subscribe(self, loop: asyncio.AbstractEventLoop) -> Subscription:
        """A new client's subscription (one that comes after the end is given the end)."""
        sub = Subscription(loop)
        with self._lock:
            self._subscribers.append(sub)
            if self._end is not None:
                sub.offer(self._end, last=True)
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        with self._lock:
            if sub in self._subscribers:
                self._subscribers.remove(sub)

    @property
    def subscribers(self) -> int:
        with self._lock:
            return len(self._subscribers)

    def publish(self, message: dict[str, Any], *, last: bool = False) -> None:
        data = json.dumps(message, separators=(",", ":"), allow_nan=False)
        if self.udp is not None:
            self.udp.send(data)
        with self._lock:
            subscribers = list(self._subscribers)
            if last:
                self._end = data
        for sub in subscribers:
            with contextlib.suppress(RuntimeError):   # its loop closed: the server is stopping
                sub.offer(data, last=last)

    def end(self, runs: int) -> None:
        """The session's last message: ``{"v": 1, "end": true, "runs": N}``."""
        self.publish({"v": VERSION, "end": True, "runs": runs}, last=True)

    def close(self) -> None:
        if self.udp is not None:
            self.udp.close()


def pose_message(frame: int, t_s: float, captured_unix_s: float, *, seen: bool, x_mm: float, y_mm: float,
                 heading_rad: float, sigma_mm: float, sigma_heading_rad: float, state: str,
                 runs: int) -> dict[str, Any]:
    """One frame's message (see the module docstring); NaN becomes null."""
    def number(v: float, digits: int, *, pose: bool = True) -> float | None:
        return round(v, digits) if (seen or not pose) and math.isfinite(v) else None

    return {"v": VERSION, "frame": frame, "t_s": round(t_s, 6), "seen": seen, "x_mm": number(x_mm, 3),
            "y_mm": number(y_mm, 3), "heading_rad": number(heading_rad, 6),
            "sigma_mm": number(sigma_mm, 3, pose=False),
            "sigma_heading_rad": number(sigma_heading_rad, 6, pose=False),
            "state": state, "runs": runs, "captured_unix_s": round(captured_unix_s, 6)}
