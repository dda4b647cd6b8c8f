"""The station's pages in a browser: the live view of a session (``--serve``), served on a
thread of its own beside the measurement, and the shared parts of every page: where it
listens, who may ask, and how it stops.

Bound to this machine (loopback) by default. Listening on any other address needs an access
token: every request must carry it (``?token=`` or ``Authorization: Bearer``), and the page says
that it is open to the network. The server is Starlette on uvicorn. The page fetches the camera
image afresh as soon as it has drawn the last one (``/stream.mjpg`` streams it as MJPEG for other
players), so a slow viewer sees fewer frames and the measurement none the slower
(:class:`station.present.liveview.LiveView`). ``/poses`` is the WebSocket of every frame's pose
for other programs (:mod:`station.io.posestream`), under the same rule: beyond loopback the
token, on loopback no page of another site (its Origin).
"""

from __future__ import annotations

import asyncio
import contextlib
import html
import ipaddress
import secrets
import socket
import threading
from collections.abc import AsyncIterator, Awaitable, Callable, Mapping, MutableMapping
from dataclasses import dataclass
from importlib import resources
from typing import Any

import anyio.to_thread
import uvicorn
from starlette.applications import Starlette
from starlette.requests import HTTPConnection, Request
from starlette.responses import HTMLResponse, JSONResponse, PlainTextResponse, Response, StreamingResponse
from starlette.routing import Route, WebSocketRoute
from starlette.websockets import WebSocket, WebSocketDisconnect

from station.errors import ServeError
from station.io.posestream import PoseFeed, stamped
from station.present.liveview import LiveView

Scope = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[MutableMapping[str, Any]]]
Send = Callable[[MutableMapping[str, Any]], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

# How long a page is still served once its session ended: four of the page's polls, so every
# open page shows the final runs before the station stops listening.
FINAL_VIEW_S = 1.0


@dataclass(frozen=True)
class Access:
    """Where a page listens and the token it asks for (None on loopback, where none is needed)."""

    host: str
    port: int
    token: str | None

    @property
    def open_to_network(self) -> bool:
        return self.token is not None


def access_for(host: str, port: int, token: str | None) -> Access:
    """Loopback needs no token; any other address gets the one given, or a new random one.

    Raises :class:`ServeError` when ``host`` is not an address of this machine's kinds.
    """
    try:
        addr = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0][4][0]
    except (OSError, UnicodeError) as err:
        raise ServeError(f"--host {host!r}: not an address to listen on ({err})") from err
    loopback = ipaddress.ip_address(str(addr).split("%")[0]).is_loopback
    if loopback:
        return Access(host, port, token)
    return Access(host, port, token or secrets.token_urlsafe(18))


class TokenGuard:
    """Refuses (403) every request without the token; pure ASGI, in front of any app.

    The token may come as ``?token=``, as ``Authorization: Bearer``, or as the cookie a page
    given the token sets, so that the relative links of a page (a report's CSV files) work.
    """

    COOKIE = "station_token"

    def __init__(self, app: ASGIApp, token: str) -> None:
        self.app, self.token = app, token

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        request = HTTPConnection(scope)
        given = request.query_params.get("token") or \
            request.headers.get("authorization", "").removeprefix("Bearer ").strip() or \
            request.cookies.get(self.COOKIE, "")
        if not secrets.compare_digest(given.encode(), self.token.encode()):
            if scope["type"] == "websocket":   # refused before the handshake: the client sees 403
                await send({"type": "websocket.close", "code": 1008})
                return
            response = PlainTextResponse(
                "403: this station page is open to the network and needs its access token "
                "(?token=... in the address, as the station printed it)", status_code=403)
            await response(scope, receive, send)
            return
        cookie = f"{self.COOKIE}={self.token}; Path=/; HttpOnly; SameSite=Strict".encode()

        async def with_cookie(message: MutableMapping[str, Any]) -> None:
            if message["type"] == "http.response.start":
                message["headers"] = [*message.get("headers", []), (b"set-cookie", cookie)]
            await send(message)

        await self.app(scope, receive, with_cookie)


class LoopbackHostGuard:
    """Refuses (403) a request to a loopback page whose Host header names another machine.

    A page on another site can reach a server on this machine's loopback by DNS rebinding (its
    name made to resolve to 127.0.0.1): the browser then sends that site's name as the Host. Only
    this machine's own names are let through; pure ASGI, in front of any app.
    """

    NAMES = ("localhost", "localhost.", "::1")

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    @classmethod
    def allowed(cls, host: str) -> bool:
        """Whether a Host header (``name[:port]``, ``[v6]:port``) is one of this machine's names."""
        name = host.rsplit("]", 1)[0].lstrip("[") if host.startswith("[") else host.rsplit(":", 1)[0]
        if name.lower() in cls.NAMES:
            return True
        try:
            return ipaddress.ip_address(name).is_loopback
        except ValueError:
            return False

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and not self.allowed(HTTPConnection(scope).headers.get("host", "")):
            response = PlainTextResponse("403: this station page answers to this machine's own names only "
                                         "(localhost, 127.0.0.1, [::1])", status_code=403)
            await response(scope, receive, send)
            return
        if scope["type"] == "websocket" and not self.allowed_socket(HTTPConnection(scope).headers):
            await send({"type": "websocket.close", "code": 1008})   # the client sees 403
            return
        await self.app(scope, receive, send)

    @classmethod
    def allowed_socket(cls, headers: Mapping[str, str]) -> bool:
        """A WebSocket's Host must be this machine's, and so must the page that opened it: a
        browser lets any site's page open a socket to loopback (no same-origin rule for
        WebSockets) and says which site in Origin. Programs send no Origin, or their own."""
        origin = headers.get("origin", "")
        if origin and origin != "null":
            origin = origin.split("://", 1)[-1]
            if not cls.allowed(origin):
                return False
        return cls.allowed(headers.get("host", ""))


def guarded(app: Starlette, access: Access) -> ASGIApp:
    return LoopbackHostGuard(app) if access.token is None else TokenGuard(app, access.token)


class WebServer:
    """uvicorn on a daemon thread: :meth:`start` returns once it listens, :meth:`stop` ends the
    open streams and joins the thread. Ctrl-C stays with the main thread (the session)."""

    def __init__(self, app: ASGIApp, access: Access, closing: threading.Event | None = None) -> None:
        self.access = access
        self.closing = closing or threading.Event()   # what the app's open streams watch
        try:
            info = socket.getaddrinfo(access.host, access.port, type=socket.SOCK_STREAM)[0]
            self._socket = socket.socket(info[0], socket.SOCK_STREAM)
            self._socket.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._socket.bind(info[4])
        except OSError as err:
            raise ServeError(f"cannot listen on {access.host}:{access.port}: {err.strerror or err} "
                             "(another station, or another program, may have the port: try --port)") from err
        self.port = int(self._socket.getsockname()[1])
        config = uvicorn.Config(app, log_level="warning", access_log=False, lifespan="off",
                                timeout_graceful_shutdown=2)
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._server.run, kwargs={"sockets": [self._socket]},
                                        name="web", daemon=True)

    @property
    def url(self) -> str:
        """The page's address, with its token."""
        return self.address("http", "/")

    def address(self, scheme: str, path: str) -> str:
        """``path`` on this server (``scheme`` http or ws), with its token."""
        host = self.access.host if ":" not in self.access.host else f"[{self.access.host}]"
        query = "" if self.access.token is None else f"?token={self.access.token}"
        return f"{scheme}://{host}:{self.port}{path}{query}"

    def start(self, timeout_s: float = 10.0) -> WebServer:
        self._thread.start()
        for _ in range(int(timeout_s / 0.02)):
            if self._server.started or not self._thread.is_alive():
                break
            threading.Event().wait(0.02)
        if not self._server.started:
            raise ServeError(f"the web view on {self.access.host}:{self.port} did not start")
        return self

    def stop(self, *, linger_s: float = 0.0) -> None:
        """Stop listening, ``linger_s`` from now (the pages' last look at a finished session)."""
        if linger_s > 0 and self._thread.is_alive():
            threading.Event().wait(linger_s)
        self.closing.set()
        self._server.should_exit = True
        self._thread.join(timeout=10.0)
        with contextlib.suppress(OSError):
            self._socket.close()


def static(name: str) -> str:
    """A file of the pages' own (``station/present/static``): HTML, CSS, JavaScript."""
    return resources.files("station.present").joinpath("static", name).read_text(encoding="utf-8")


def filled(name: str, **fields: str) -> str:
    """A static page with its ``{field}`` places filled (the values are HTML already)."""
    text = static(name)
    for key, value in fields.items():
        text = text.replace("{" + key + "}", value)
    return text


def open_banner(access: Access) -> str:
    """What a page says when it is open beyond this machine."""
    if not access.open_to_network:
        return ""
    return (f'<p class="open">This page is open to the network on {html.escape(access.host)}: every request '
            "needs the access token the station printed. Share the address only with those who should see "
            "it.</p>")


def query(access: Access) -> str:
    """The token, as a link on a page must carry it."""
    return "" if access.token is None else f"?token={html.escape(access.token)}"


def asset(name: str, media_type: str) -> Route:
    async def endpoint(request: Request) -> Response:
        return Response(static(name), media_type=media_type)

    return Route(f"/{name}", endpoint)


ASSETS = [asset("style.css", "text/css"), asset("live.js", "text/javascript")]


def live_app(view: LiveView, access: Access, closing: threading.Event,
             feed: PoseFeed | None = None) -> ASGIApp:
    """The live view's routes: the page, the MJPEG stream, one frame, the state as JSON, and with
    a ``feed`` the WebSocket of every frame's pose (``/poses``, :mod:`station.io.posestream`)."""

    async def page(request: Request) -> Response:
        return HTMLResponse(filled("live.html", title=html.escape(view.title), banner=open_banner(access),
                                   token=html.escape(access.token or ""), query=query(access)))

    async def frame(request: Request) -> Response:
        _, data = await anyio.to_thread.run_sync(view.jpeg)
        if not data:
            return PlainTextResponse("no frame yet", status_code=503)
        return Response(data, media_type="image/jpeg", headers={"Cache-Control": "no-store"})

    async def stream(request: Request) -> Response:
        async def parts() -> AsyncIterator[bytes]:
            last = -1
            while not closing.is_set():
                version, data = await anyio.to_thread.run_sync(view.jpeg)
                if data and version != last:
                    last = version
                    yield b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: %d\r\n\r\n%s\r\n" % (
                        len(data), data)
                await asyncio.sleep(1.0 / view.max_fps)

        return StreamingResponse(parts(), media_type="multipart/x-mixed-replace; boundary=frame",
                                 headers={"Cache-Control": "no-store"})

    async def state(request: Request) -> Response:
        return JSONResponse(view.state_json(), headers={"Cache-Control": "no-store"})

    async def poses(socket: WebSocket) -> None:
        assert feed is not None
        await socket.accept()
        sub = feed.subscribe(asyncio.get_running_loop())
        try:
            while not closing.is_set() and not (sub.ended and sub.empty):
                data = await sub.get(timeout_s=0.25)
                if data is not None:
                    await socket.send_text(stamped(data))
            await socket.close()
        except (WebSocketDisconnect, OSError, RuntimeError):   # the client went away first
            pass
        finally:
            feed.unsubscribe(sub)

    sockets = [] if feed is None else [WebSocketRoute("/poses", poses)]
    app = Starlette(routes=[Route("/", page), Route("/frame.jpg", frame), Route("/stream.mjpg", stream),
                            Route("/state.json", state), *ASSETS, *sockets])
    return guarded(app, access)


def serve_live(view: LiveView, access: Access, feed: PoseFeed | None = None) -> WebServer:
    """The live view of ``view``, listening (started) on ``access``; with ``feed``, its poses too."""
    closing = threading.Event()
    return WebServer(live_app(view, access, closing, feed), access, closing).start()
