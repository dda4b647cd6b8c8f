"""The robot's pose of every frame, sent as it is measured: one JSON object per UDP datagram.

For a lab's controller or logger on the same network (any language reads it). Each datagram is
one UTF-8 JSON object (a "JSON line" without its newline)::

    {"v": 1, "frame": 412, "t_s": 13.733, "seen": true, "x_mm": 812.41, "y_mm": -3.07,
     "heading_rad": 0.0124, "state": "moving", "runs": 1,
     "captured_unix_s": 1766400013.733120, "sent_unix_s": 1766400013.741502}

``t_s`` is the session's clock (the video's); ``captured_unix_s`` when the frame left the
decoder, ``sent_unix_s`` when the datagram left: their difference is the station's latency. A
frame without the marker has ``seen`` false and nulls for the pose. ``state`` is "rest",
"moving" or "lost"; ``runs`` the runs reported so far. Sending never waits and never fails the
session: a receiver that is not listening costs a counted error, nothing more.
"""

from __future__ import annotations

import json
import math
import socket
import time
from dataclasses import dataclass
from typing import Any

from station.errors import StationError

DEFAULT_HOST = "127.0.0.1"   # this machine only, unless told otherwise
VERSION = 1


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


class UdpPoses:
    """Sends each pose to one UDP target; counts what could not be sent."""

    def __init__(self, target: UdpTarget) -> None:
        self.target = target
        family = socket.AF_INET6 if ":" in target.host else socket.AF_INET
        self._socket = socket.socket(family, socket.SOCK_DGRAM)
        self._socket.setblocking(False)
        self.sent = 0
        self.failed = 0

    def send(self, message: dict[str, Any]) -> None:
        message["sent_unix_s"] = round(time.time(), 6)
        data = json.dumps(message, separators=(",", ":"), allow_nan=False).encode()
        try:
            self._socket.sendto(data, (self.target.host, self.target.port))
            self.sent += 1
        except OSError:   # nobody listening (ICMP refused), a full buffer, a network gone
            self.failed += 1

    def close(self) -> None:
        self._socket.close()


def pose_message(frame: int, t_s: float, captured_unix_s: float, *, seen: bool, x_mm: float, y_mm: float,
                 heading_rad: float, state: str, runs: int) -> dict[str, Any]:
    """One frame's datagram (see the module docstring); NaN becomes null."""
    def number(v: float, digits: int) -> float | None:
        return round(v, digits) if seen and math.isfinite(v) else None

    return {"v": VERSION, "frame": frame, "t_s": round(t_s, 6), "seen": seen, "x_mm": number(x_mm, 3),
            "y_mm": number(y_mm, 3), "heading_rad": number(heading_rad, 6), "state": state, "runs": runs,
            "captured_unix_s": round(captured_unix_s, 6)}
