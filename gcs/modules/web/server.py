"""The live map's HTTP server: aiohttp on its own thread and event loop.

Routes (all relative, so the page works behind any prefix):
  GET  /                    the page (gcs/modules/web/static/index.html)
  GET  /static/...          its script, style and the vendored Leaflet
  GET  /api/static          what does not move (region, fence, importance, planned drops)
  GET  /api/importance.png  the importance field as a translucent image
  GET  /api/state           the live snapshot (t, loss, vehicles, drops, cells, trails, events)
  GET  /api/ws              WebSocket: one {"kind": "state"} snapshot, then {"kind": "delta"}
                            increments at <= push_hz (gcs.modules.web.delta; the page sends
                            "state" for a snapshot again) and {"kind": "events"} batches, an
                            urgent one (a drop) at once
  POST /api/command         {"command", "vehicle", "confirm"} -> the operator's results
  GET  /tiles/{z}/{x}/{y}   a local tile folder (--tiles), if one was given

Security: every request needs the token, on loopback too (?token=, the X-GCS-Token header,
or the HttpOnly SameSite=Strict cookie the page gets on its first load from the printed
address, as Jupyter does): 401 for a read without it, 403 for a command or WebSocket. The
Host header must name this server (no DNS rebinding), a POST or WebSocket from a page of
another origin is refused, and a command must be JSON (no cross-site form can send one).
Connections are bounded (gcs.modules.web.limits: at most MAX_CONNECTIONS, a request head
within HEADER_TIMEOUT_S, descriptors kept for the run's files, one log line per kind of
failure per second).
"""

from __future__ import annotations

import asyncio
import hmac
import json
import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from aiohttp import WSMsgType, web

from gcs.modules.web.delta import state_delta
from gcs.modules.web.limits import (
    KEEPALIVE_TIMEOUT_S,
    ConnectionLimits,
    LimitedProtocol,
    OncePerSecond,
    quiet_web_logs,
)

log = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).parent / "static"
TOKEN_COOKIE = "gcs_token"
TILE_SUFFIXES = (".png", ".jpg", ".jpeg", ".webp")
COMMANDS = ("hold", "resume", "rtl", "land", "abort")


class WebServer:
    """Serves the page and pushes what `state()` and `events_since()` return."""

    def __init__(self, *, host: str, port: int, token: str | None,
                 static: Callable[[], bytes], importance_png: Callable[[], bytes],
                 state: Callable[..., dict[str, Any]],
                 events_since: Callable[[int], tuple[int, list[dict[str, Any]]]],
                 command: Callable[[str, str | None], tuple[int, dict[str, Any]]],
                 tiles: Path | None = None, push_hz: float = 4.0,
                 urgent_min_interval_s: float = 0.1) -> None:
        self.host, self.port, self.token = host, port, token
        self._static, self._importance_png = static, importance_png
        self._state, self._events_since, self._command = state, events_since, command
        self._tiles = tiles
        self.push_interval_s = 1.0 / push_hz
        self.urgent_min_interval_s = urgent_min_interval_s
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._runner: web.AppRunner | None = None
        self._clients: set[web.WebSocketResponse] = set()
        self._urgent: asyncio.Event | None = None
        self._stopping: asyncio.Event | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self.limits = ConnectionLimits()
        self._listener: asyncio.base_events.Server | None = None
        self.pushes = 0  # state messages sent (to all clients: one count per push)
        self.push_bytes = 0  # their size, once per push (not per client)
        self._version = 0  # of the last snapshot the increments are taken against
        self._base: dict[str, Any] | None = None  # that snapshot, without its trails
        self.cpu_s: float | None = None  # the server thread's CPU time, once it has stopped

    # Life ----------------------------------------------------------------------------------
    def start(self, timeout: float = 10.0) -> None:
        """Bind and serve on a thread; OSError if the address cannot be bound."""
        self._thread = threading.Thread(target=self._serve, name="gcs-web", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise OSError(f"the web server did not start within {timeout:g} s")
        if self._error is not None:
            raise self._error

    def _serve(self) -> None:
        loop = self._loop = asyncio.new_event_loop()
        asyncio.set_event_loop(loop)
        quiet_web_logs()
        loop.set_exception_handler(_quiet_exception_handler())
        try:
            loop.run_until_complete(self._bind())
        except BaseException as exc:  # reported to start()
            self._error = exc if isinstance(exc, OSError) else OSError(str(exc))
            self._ready.set()
            loop.close()
            return
        self._ready.set()
        try:
            loop.run_until_complete(self._push_loop())
        finally:
            loop.run_until_complete(self._shutdown())
            loop.close()
            self.cpu_s = time.thread_time()  # everything the map cost on this thread

    async def _bind(self) -> None:
        self._urgent, self._stopping = asyncio.Event(), asyncio.Event()
        app = web.Application(middlewares=[self._guard], client_max_size=64 * 1024)
        app.add_routes([
            web.get("/", self._index),
            web.get("/api/static", self._get_static),
            web.get("/api/importance.png", self._get_importance),
            web.get("/api/state", self._get_state),
            web.get("/api/ws", self._ws),
            web.post("/api/command", self._post_command),
            web.get("/tiles/{z}/{x}/{y}", self._tile),
            web.static("/static", STATIC_DIR, follow_symlinks=False),
        ])
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False,
                                     keepalive_timeout=KEEPALIVE_TIMEOUT_S)
        await self._runner.setup()
        server, limits = self._runner.server, self.limits
        assert server is not None
        # Each connection's aiohttp protocol behind the limits (a TCPSite has no hook).
        self._listener = await asyncio.get_running_loop().create_server(
            lambda: LimitedProtocol(server(), limits), self.host, self.port,
            reuse_address=True, backlog=128)
        sockets = self._listener.sockets
        if sockets:
            self.port = int(sockets[0].getsockname()[1])

    def urgent(self) -> None:
        """Push now (a drop, an autopilot message): from any thread."""
        loop, flag = self._loop, self._urgent
        if loop is not None and flag is not None and not loop.is_closed():
            loop.call_soon_threadsafe(flag.set)

    def stop(self, timeout: float = 5.0) -> None:
        """One last push to every page, then close them and the socket."""
        loop, stopping = self._loop, self._stopping
        if loop is not None and stopping is not None and not loop.is_closed():
            loop.call_soon_threadsafe(stopping.set)
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    async def _shutdown(self) -> None:
        if self._listener is not None:
            self._listener.close()
        for ws in list(self._clients):
            await ws.close(code=1001, message=b"the run is over")
        if self._runner is not None:
            await self._runner.cleanup()

    # Pushing -------------------------------------------------------------------------------
    async def _push_loop(self) -> None:
        assert self._urgent is not None and self._stopping is not None
        loop = asyncio.get_running_loop()
        last_seq = 0
        last_push = 0.0
        while True:
            stop_wait = asyncio.ensure_future(self._stopping.wait())
            urgent_wait = asyncio.ensure_future(self._urgent.wait())
            await asyncio.wait({stop_wait, urgent_wait}, timeout=self.push_interval_s,
                               return_when=asyncio.FIRST_COMPLETED)
            for fut in (stop_wait, urgent_wait):
                fut.cancel()
            stopping = self._stopping.is_set()
            if self._urgent.is_set():  # bounded: urgent pushes no closer than the minimum
                self._urgent.clear()
                wait = self.urgent_min_interval_s - (loop.time() - last_push)
                if wait > 0 and not stopping:
                    await asyncio.sleep(wait)
            last_push = loop.time()
            if self._clients:
                last_seq = await self._push(last_seq)
            if stopping:
                return

    def _rebase(self, snapshot: dict[str, Any]) -> None:
        self._version += 1
        self._base = {k: v for k, v in snapshot.items() if k != "trails"}

    def _full(self, *, rebase: bool) -> str:
        """A full snapshot for one page; `rebase`: the next increments are taken from it
        (no other page is waiting for an increment from the last base)."""
        snapshot = self._state(with_events=True)
        if rebase or self._base is None:
            self._rebase(snapshot)
        return json.dumps({"kind": "state", "version": self._version, **snapshot},
                          separators=(",", ":"))

    def _increment(self) -> str:
        base = self._base
        assert base is not None
        new = self._state(trails_from=base.get("trail_counts", {}))
        delta = state_delta(base, new)
        self._base = {k: v for k, v in new.items() if k != "trails"}
        self._version += 1
        return json.dumps({"kind": "delta", "version": self._version,
                           "base": self._version - 1, **delta}, separators=(",", ":"))

    async def _push(self, last_seq: int) -> int:
        seq, events = self._events_since(last_seq)
        messages = []
        if events:
            messages.append(json.dumps({"kind": "events", "events": events},
                                       separators=(",", ":")))
        messages.append(self._increment() if self._base is not None
                        else self._full(rebase=True))
        self.pushes += 1
        self.push_bytes += len(messages[-1])
        for ws in list(self._clients):
            for text in messages:
                try:
                    await ws.send_str(text)
                except (ConnectionError, RuntimeError):
                    self._clients.discard(ws)
                    break
        return seq

    # Guard ---------------------------------------------------------------------------------
    @web.middleware
    async def _guard(self, request: web.Request, handler: Any) -> web.StreamResponse:
        host = (request.host or "").lower()
        if not self._host_allowed(host):
            return _error(421, f"this server does not answer for host {host!r}")
        origin = request.headers.get("Origin")
        changes = request.method != "GET" or request.path == "/api/ws"
        if changes and origin is not None and origin.lower() != f"{request.scheme}://{host}":
            return _error(403, "a page of another origin may not command this GCS")
        if self.token is not None and not self._has_token(request):
            return _error(403 if changes else 401,
                          "this map needs its token: open the address printed on the "
                          "GCS console (it ends in ?token=...)")
        response = await handler(request)
        if self.token is not None and request.query.get("token") and request.path == "/":
            response.set_cookie(TOKEN_COOKIE, self.token, httponly=True, samesite="Strict")
        return response

    def _host_allowed(self, host: str) -> bool:
        if self.host in ("0.0.0.0", "::", ""):
            return True  # every interface: any name that reaches it (the token guards)
        name = host.rsplit(":", 1)[0] if not host.endswith("]") else host
        name = name.strip("[]")
        allowed = {self.host.lower()}
        if self.host in ("127.0.0.1", "::1", "localhost"):
            allowed |= {"127.0.0.1", "localhost", "::1"}
        return name in allowed

    def _has_token(self, request: web.Request) -> bool:
        assert self.token is not None
        given = (request.query.get("token") or request.headers.get("X-GCS-Token")
                 or request.cookies.get(TOKEN_COOKIE) or "")
        return hmac.compare_digest(given.encode(), self.token.encode())

    # Handlers ------------------------------------------------------------------------------
    async def _index(self, _request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC_DIR / "index.html",
                                headers={"Cache-Control": "no-store"})

    async def _get_static(self, _request: web.Request) -> web.Response:
        return web.Response(body=self._static(), content_type="application/json")

    async def _get_importance(self, _request: web.Request) -> web.Response:
        # The page asks for it again, with ?v=N, when the live estimate replaces phi. Drawn
        # off the event loop: the first drawing (matplotlib's import and phi on a grid) took
        # ~2 s, in which the page's state and WebSocket waited and the map stayed empty.
        png = await asyncio.get_running_loop().run_in_executor(None, self._importance_png)
        return web.Response(body=png, content_type="image/png",
                            headers={"Cache-Control": "max-age=3600"})

    async def _get_state(self, _request: web.Request) -> web.Response:
        return web.json_response(self._state(with_events=True),
                                 dumps=lambda o: json.dumps(o, separators=(",", ":")))

    async def _ws(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=20.0)
        await ws.prepare(request)
        alone = not self._clients
        self._clients.add(ws)
        try:
            await ws.send_str(self._full(rebase=alone))
            async for msg in ws:  # "state": a page that missed an increment
                if msg.type in (WSMsgType.ERROR, WSMsgType.CLOSE):
                    break
                if msg.type == WSMsgType.TEXT and msg.data == "state":
                    await ws.send_str(self._full(rebase=len(self._clients) == 1))
        finally:
            self._clients.discard(ws)
        return ws

    async def _post_command(self, request: web.Request) -> web.Response:
        if request.content_type != "application/json":
            return _error(415, "send the command as application/json")
        try:
            body = await request.json()
        except (ValueError, UnicodeDecodeError):
            return _error(400, "the body is not JSON")
        if not isinstance(body, dict):
            return _error(400, "the body must be a JSON object")
        command, vehicle = body.get("command"), body.get("vehicle")
        if command not in COMMANDS:
            return _error(400, f"command must be one of {', '.join(COMMANDS)}")
        if vehicle is not None and not isinstance(vehicle, str):
            return _error(400, "vehicle must be a vehicle id or null (all)")
        if command == "abort" and body.get("confirm") is not True:
            return _error(400, "abort needs \"confirm\": true")
        loop = asyncio.get_running_loop()
        status, payload = await loop.run_in_executor(None, self._command, command, vehicle)
        self.urgent()
        return web.json_response(payload, status=status)

    async def _tile(self, request: web.Request) -> web.StreamResponse:
        if self._tiles is None:
            raise web.HTTPNotFound()
        try:
            z, x = int(request.match_info["z"]), int(request.match_info["x"])
            y = int(request.match_info["y"].split(".", 1)[0])
        except ValueError:
            raise web.HTTPNotFound() from None
        for suffix in TILE_SUFFIXES:
            path = self._tiles / str(z) / str(x) / f"{y}{suffix}"
            if path.is_file():
                return web.FileResponse(path)
        raise web.HTTPNotFound()


def _error(status: int, message: str) -> web.Response:
    return web.json_response({"error": message}, status=status)


def _quiet_exception_handler() -> Any:
    """The loop's exception handler, through a once-per-second filter per kind (a full
    descriptor table makes every accept fail; that is one line a second, not thousands)."""
    limiter = OncePerSecond()

    def handle(loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        exc = context.get("exception")
        record = logging.LogRecord("gcs.web", logging.ERROR, __file__, 0,
                                   str(context.get("message", "")), None, None)
        record.exc_info = (type(exc), exc, None) if exc is not None else None
        if limiter.filter(record):
            why = f": {type(exc).__name__}: {exc}" if exc is not None else ""
            log.error("web server: %s%s", record.getMessage(), why)

    return handle
