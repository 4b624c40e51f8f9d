"""The live page's HTTP and WebSocket server (aiohttp), on its own thread and event loop.

Routes:

* ``GET /``: the page (viewer/static/index.html); ``GET /static/<file>``: its script and style;
* ``GET /snapshot.json``: the current snapshot, once (for scripts and curl);
* ``GET /ws``: the WebSocket. The server sends ``hello`` (the fleet and the scenario document,
  viewer/scene.py) and the current snapshot at once, then a snapshot whenever the state changed,
  at most ``rate_hz`` times a second. The page asks ``{"type": "scan", "robot_id": ID}`` and
  ``{"type": "camera", "robot_id": ID}``; the answers are a ``scan`` (map-frame points, ranges,
  angles: FleetState.scan_points) and a ``camera`` (the latest frame as base64 JPEG). docs/view.md
  lists every message.

A slow page never holds anything up: each client has one slot for the newest snapshot (an
unsent one is replaced, and counted as dropped) and a short queue of answers (the oldest is
dropped when full), drained by its own task; a send that takes longer than ``send_timeout_s``
closes that client. The state is read under its lock for the few microseconds a snapshot takes;
the Zenoh side only ever writes to the state.
"""

from __future__ import annotations

import asyncio
import base64
import json
import logging
import threading
from collections import deque
from importlib import resources
from pathlib import Path

import cv2
from aiohttp import WSMsgType, web

from protocol.errors import SetupError

from .state import FleetState

log = logging.getLogger("boxpush.view.web")

STATIC_DIR = Path(str(resources.files("viewer") / "static"))
JPEG_QUALITY = 85


class Client:
    """One page's WebSocket with its bounded outbox: a snapshot slot and ``max_replies``
    answers."""

    def __init__(self, ws: web.WebSocketResponse, max_replies: int, send_timeout_s: float) -> None:
        self.ws = ws
        self.snapshot: str | None = None
        self.version = -1  # the state version of the last snapshot queued
        self.replies: deque[str] = deque(maxlen=max_replies)
        self.wake = asyncio.Event()
        self.dropped_snapshots = 0
        self.dropped_replies = 0
        self.sent = 0
        self._timeout = send_timeout_s

    def offer_snapshot(self, text: str, version: int) -> None:
        """Queue the snapshot ``text`` of state version ``version`` (replacing an unsent one)."""
        if self.snapshot is not None:
            self.dropped_snapshots += 1
        self.snapshot = text
        self.version = version
        self.wake.set()

    def offer_reply(self, text: str) -> None:
        if len(self.replies) == self.replies.maxlen:
            self.dropped_replies += 1
        self.replies.append(text)
        self.wake.set()

    async def pump(self) -> None:
        """Send what the outbox holds, answers first, until the socket closes."""
        while not self.ws.closed:
            await self.wake.wait()
            self.wake.clear()
            while not self.ws.closed and (self.replies or self.snapshot is not None):
                if self.replies:
                    text = self.replies.popleft()
                else:
                    text, self.snapshot = self.snapshot, None
                try:
                    await asyncio.wait_for(self.ws.send_str(text), self._timeout)
                except (asyncio.TimeoutError, ConnectionError, RuntimeError) as e:
                    log.info("closing a page that does not keep up: %r", e)
                    await self.ws.close()
                    return
                self.sent += 1


def camera_reply(frame) -> str:
    """A CameraFrame as the ``camera`` answer: JPEG, base64 (runs off the event loop)."""
    ok, buf = cv2.imencode(".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        return json.dumps({"type": "camera", "robot_id": frame.robot_id,
                           "error": "the frame could not be encoded"})
    return json.dumps({"type": "camera", "robot_id": frame.robot_id, "stamp": frame.stamp,
                       "width": frame.width, "height": frame.height, "mime": "image/jpeg",
                       "data": base64.b64encode(buf.tobytes()).decode("ascii")})


class WebServer:
    """Serves ``state`` and the scenario document ``scene`` on ``host:port`` (port 0: any free
    port; :attr:`port` says which). :meth:`start` returns once it listens (SetupError if it
    cannot bind); :meth:`stop` closes every socket and ends the thread."""

    def __init__(self, state: FleetState, scene: dict, host: str, port: int, *,
                 rate_hz: float = 5.0, max_replies: int = 4, send_timeout_s: float = 10.0) -> None:
        self.state, self.scene = state, scene
        self.host, self.port = host, port
        self.period_s = 1.0 / rate_hz
        self.max_replies, self.send_timeout_s = max_replies, send_timeout_s
        self.clients: set[Client] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._stopped: asyncio.Event | None = None

    def outboxes(self) -> dict[str, int]:
        """The pages' outboxes now: pages connected, snapshots and answers queued in them
        (read from another thread: may raise if a page connects meanwhile)."""
        clients = list(self.clients)
        return {"pages": len(clients),
                "outbox_snapshots": sum(c.snapshot is not None for c in clients),
                "outbox_replies": sum(len(c.replies) for c in clients)}

    # --- life cycle (caller's thread) ------------------------------------------------------

    def start(self, timeout_s: float = 10.0) -> None:
        self._thread = threading.Thread(target=self._run, name="view-web", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise SetupError(f"the web server did not start on {self.host}:{self.port}")
        if self._error is not None:
            raise SetupError(f"cannot serve on {self.host}:{self.port}: {self._error}")

    def stop(self, timeout_s: float = 5.0) -> None:
        if self._loop is not None and self._stopped is not None and self._thread.is_alive():
            try:
                self._loop.call_soon_threadsafe(self._stopped.set)
            except RuntimeError:  # the loop closed meanwhile
                pass
        if self._thread is not None:
            self._thread.join(timeout_s)

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    # --- the event loop's thread -------------------------------------------------------------

    def _run(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._serve())
        except BaseException as e:  # reported to start() if it happened before ready
            if not self._ready.is_set():
                self._error = e
                self._ready.set()
            else:
                log.exception("web server failed")
        finally:
            loop.close()

    def app(self) -> web.Application:
        app = web.Application()
        app.router.add_get("/", self._index)
        app.router.add_get("/snapshot.json", self._snapshot)
        app.router.add_get("/ws", self._ws)
        app.router.add_static("/static", STATIC_DIR, append_version=False)
        return app

    async def _serve(self) -> None:
        self._stopped = asyncio.Event()
        runner = web.AppRunner(self.app(), access_log=None, handle_signals=False)
        await runner.setup()
        try:
            site = web.TCPSite(runner, self.host, self.port, reuse_address=True)
            await site.start()
            self.port = runner.addresses[0][1]
            self._ready.set()
            log.info("serving the live view on %s", self.url)
            pusher = asyncio.ensure_future(self._push_snapshots())
            await self._stopped.wait()
            pusher.cancel()
            for c in list(self.clients):
                await c.ws.close()
        finally:
            await runner.cleanup()

    async def _push_snapshots(self) -> None:
        while True:
            await asyncio.sleep(self.period_s)
            version = self.state.version
            behind = [c for c in self.clients if c.version != version]
            if not behind:
                continue
            snap = self.state.snapshot()
            text = json.dumps(snap)
            for c in behind:
                c.offer_snapshot(text, snap["version"])

    async def _index(self, _request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-cache"})

    async def _snapshot(self, _request: web.Request) -> web.Response:
        return web.json_response(self.state.snapshot())

    async def _ws(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=20.0, max_msg_size=64 * 1024)
        await ws.prepare(request)
        client = Client(ws, self.max_replies, self.send_timeout_s)
        client.offer_reply(json.dumps({"type": "hello", "fleet": self.state.fleet,
                                       "scenario": self.scene,
                                       "rate_hz": round(1.0 / self.period_s, 3)}))
        snap = self.state.snapshot()
        client.offer_snapshot(json.dumps(snap), snap["version"])
        self.clients.add(client)
        pump = asyncio.ensure_future(client.pump())
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:
                    client.offer_reply(await self._answer(msg.data))
                elif msg.type == WSMsgType.ERROR:
                    break
        finally:
            self.clients.discard(client)
            pump.cancel()
        return ws

    async def _answer(self, text: str) -> str:
        """The answer to one request from a page (always a JSON text, an ``error`` if bad)."""
        try:
            req = json.loads(text)
            kind, rid = req["type"], req["robot_id"]
            if not isinstance(rid, str):
                raise TypeError("robot_id must be a string")
        except (ValueError, KeyError, TypeError) as e:
            return json.dumps({"type": "error", "message": f"bad request {text[:200]!r}: {e!r}"})
        if kind == "scan":
            scan = self.state.scan_points(rid)
            return json.dumps(scan if scan is not None else
                              {"type": "scan", "robot_id": rid, "error": "no scan yet"})
        if kind == "camera":
            frame = self.state.camera(rid)
            if frame is None:
                return json.dumps({"type": "camera", "robot_id": rid, "error": "no frame yet"})
            return await asyncio.to_thread(camera_reply, frame)
        return json.dumps({"type": "error", "message": f"unknown request type {kind!r}"})
