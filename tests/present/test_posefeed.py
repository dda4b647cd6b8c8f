"""The WebSocket of poses (``/poses`` of the live view): who may subscribe, and a client too slow
to take every message. The messages of a whole live session: tests/app/test_live.py."""

from __future__ import annotations

import asyncio
import json
import socket
import threading
import time
from pathlib import Path

import pytest
from helpers import config_with_true_lens
from websockets.exceptions import InvalidStatus
from websockets.sync.client import ClientConnection, connect

from station.io.config import load_config
from station.io.posestream import BACKLOG, PoseFeed, pose_message
from station.present.liveview import LiveView
from station.present.web import WebServer, access_for, serve_live
from station.synth.render import RenderedScene


def _message(frame: int) -> dict[str, object]:
    return pose_message(frame, frame / 30, time.time(), seen=True, x_mm=1.0, y_mm=2.0, heading_rad=0.1,
                        sigma_mm=0.3, sigma_heading_rad=0.001, state="rest", runs=0)


def _first(ws: ClientConnection, feed: PoseFeed) -> dict[str, object]:
    """Publish until the subscription is in, then the first message that arrives."""
    deadline = time.monotonic() + 5
    while feed.subscribers == 0:
        assert time.monotonic() < deadline
        time.sleep(0.01)
    feed.publish(_message(7))
    return dict(json.loads(ws.recv(timeout=5)))


def _refused(url: str, **kwargs: object) -> int:
    with pytest.raises(InvalidStatus) as err:
        connect(url, open_timeout=5, **kwargs)   # type: ignore[arg-type]
    return int(err.value.response.status_code)


def _handshake(port: int, host: str) -> str:
    """The status line of a WebSocket handshake that names ``host`` (as a rebound DNS name would)."""
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        s.sendall(f"GET /poses HTTP/1.1\r\nHost: {host}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                  "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n".encode())
        return s.recv(4096).decode(errors="replace").split("\r\n")[0]


@pytest.fixture()
def view(scene: RenderedScene, tmp_path: Path) -> LiveView:
    return LiveView(load_config(config_with_true_lens(scene, tmp_path)), title="camera 0")


def _serve(view: LiveView, host: str) -> tuple[WebServer, PoseFeed]:
    feed = PoseFeed()
    return serve_live(view, access_for(host, 0, None), feed), feed


def test_beyond_this_machine_a_subscriber_needs_the_token(view: LiveView) -> None:
    server, feed = _serve(view, "0.0.0.0")
    try:
        token = server.access.token
        url = f"ws://127.0.0.1:{server.port}/poses"
        assert _refused(url) == 403
        assert _refused(url + "?token=wrong") == 403
        with connect(url + f"?token={token}", open_timeout=5) as ws:
            assert _first(ws, feed)["frame"] == 7
        with connect(url, additional_headers={"Authorization": f"Bearer {token}"}, open_timeout=5) as ws:
            message = _first(ws, feed)
        assert message["frame"] == 7 and float(message["sent_unix_s"]) >= float(message["captured_unix_s"])
        assert server.address("ws", "/poses").endswith(f"/poses?token={token}")
    finally:
        server.stop()


def test_on_this_machine_no_other_sites_page_may_subscribe(view: LiveView) -> None:
    """A browser lets any site's page open a WebSocket to loopback: the station refuses every
    Origin but its own machine's, and a Host that names another machine (DNS rebinding)."""
    server, feed = _serve(view, "127.0.0.1")
    try:
        url = f"ws://127.0.0.1:{server.port}/poses"
        assert _refused(url, origin="http://evil.example") == 403
        assert _handshake(server.port, "evil.example").startswith("HTTP/1.1 403")
        assert _handshake(server.port, f"127.0.0.1:{server.port}").startswith("HTTP/1.1 101")
        for origin in (None, f"http://127.0.0.1:{server.port}", f"http://localhost:{server.port}"):
            with connect(url, origin=origin, open_timeout=5) as ws:   # type: ignore[arg-type]
                assert _first(ws, feed)["x_mm"] == 1.0
        # A program that comes after the session ended is told so, and the socket closes.
        feed.end(3)
        with connect(url, open_timeout=5) as ws:
            last = [json.loads(m) for m in ws][-1]
        assert last == {"v": 1, "end": True, "runs": 3, "sent_unix_s": pytest.approx(time.time(), abs=10)}
    finally:
        server.stop()


def test_a_client_that_falls_behind_loses_the_oldest_messages_and_is_told() -> None:
    async def main() -> list[dict[str, object]]:
        feed = PoseFeed()
        sub = feed.subscribe(asyncio.get_running_loop())
        # The measurement's thread publishes while the client's task is busy elsewhere.
        publisher = threading.Thread(target=lambda: [feed.publish(_message(i)) for i in range(200)])
        publisher.start()
        publisher.join()
        await asyncio.sleep(0.05)   # the hand-overs run on the loop
        got = []
        while (data := await sub.get(timeout_s=0.05)) is not None:
            got.append(json.loads(data))
        return got

    got = asyncio.run(main())
    assert [m["frame"] for m in got] == list(range(200 - BACKLOG, 200))   # the newest, in order
    assert got[0]["skipped"] == 200 - BACKLOG and all("skipped" not in m for m in got[1:])
