"""viewer/web.py: the page, the WebSocket's messages and the bounded outbox, on a state fed by
hand (no Zenoh, no browser)."""

from __future__ import annotations

import asyncio
import base64
import json
import urllib.request

import aiohttp
import cv2
import numpy as np
import pytest

from viewer.state import FleetState
from viewer.web import Client, WebServer

from view_msgs import box_map, camera_msg, fused, pose_msg, scan_msg

SCENE = {"name": "t", "arena": {"origin": [0, 0], "width_m": 10, "depth_m": 8}, "obstacles": [],
         "robots": [{"id": "r1", "radius_m": 0.2}], "default_box_size_m": [1, 0.5],
         "face_layout": None, "colours": {}}


@pytest.fixture
def served():
    state = FleetState("default")
    server = WebServer(state, SCENE, "127.0.0.1", 0, rate_hz=20.0)
    server.start()
    try:
        yield state, server
    finally:
        server.stop()


def get(url: str) -> tuple[str, str]:
    with urllib.request.urlopen(url, timeout=5) as r:
        return r.headers["Content-Type"], r.read().decode()


def test_the_page_and_its_files_are_served(served):
    _, server = served
    kind, html = get(server.url)
    assert kind.startswith("text/html") and "/static/app.js" in html and 'id="robots"' in html
    for name, mime in (("app.js", "javascript"), ("style.css", "text/css")):
        kind, text = get(f"{server.url}static/{name}")
        assert mime in kind and len(text) > 500
    kind, text = get(f"{server.url}snapshot.json")
    assert json.loads(text)["title"] == "boxpush default: 0 robots, 0 boxes"


async def _recv(ws, kind: str, timeout: float = 5.0) -> dict:
    while True:
        msg = json.loads(await asyncio.wait_for(ws.receive_str(), timeout))
        if msg["type"] == kind:
            return msg


def test_websocket_hello_snapshots_scan_and_camera(served):
    state, server = served
    state.update(pose_msg("r1", stamp=1.0, x=1.0, y=2.0, theta=0.0))

    async def talk():
        async with aiohttp.ClientSession() as http:
            async with http.ws_connect(f"ws://127.0.0.1:{server.port}/ws") as ws:
                hello = json.loads(await ws.receive_str())
                assert hello["type"] == "hello" and hello["scenario"] == SCENE
                snap = await _recv(ws, "snapshot")
                assert snap["title"] == "boxpush default: 1 robots, 0 boxes"
                # A change reaches the page as a new snapshot.
                state.update(box_map([fused("m1"), fused("m2")], stamp=2.0))
                snap = await _recv(ws, "snapshot")
                assert snap["title"] == "boxpush default: 1 robots, 2 boxes"
                await ws.send_str(json.dumps({"type": "scan", "robot_id": "r1"}))
                assert (await _recv(ws, "scan"))["error"] == "no scan yet"
                state.update(scan_msg("r1", stamp=1.0, ranges=(1.0, 8.0, 2.0)))
                await ws.send_str(json.dumps({"type": "scan", "robot_id": "r1"}))
                scan = await _recv(ws, "scan")
                assert np.allclose(scan["points"], [[1.1, 1.0], [1.1, 4.0]], atol=1e-3)
                state.update(camera_msg("r1"))
                await ws.send_str(json.dumps({"type": "camera", "robot_id": "r1"}))
                cam = await _recv(ws, "camera")
                img = cv2.imdecode(np.frombuffer(base64.b64decode(cam["data"]), np.uint8),
                                   cv2.IMREAD_COLOR)
                assert cam["mime"] == "image/jpeg" and img.shape == (240, 320, 3)
                assert img[120, 40, 2] > 200 and img[120, 280, 2] < 40  # red left, black right
                await ws.send_str("not json")
                assert "bad request" in (await _recv(ws, "error"))["message"]
                await ws.send_str(json.dumps({"type": "teleport", "robot_id": "r1"}))
                assert "unknown request" in (await _recv(ws, "error"))["message"]

    asyncio.run(talk())


def test_no_snapshot_is_sent_while_nothing_changes(served):
    state, server = served
    state.update(pose_msg("r1"))

    async def talk():
        async with aiohttp.ClientSession() as http:
            async with http.ws_connect(f"ws://127.0.0.1:{server.port}/ws") as ws:
                await _recv(ws, "hello")
                first = await _recv(ws, "snapshot")
                with pytest.raises(asyncio.TimeoutError):  # 20 Hz: 10 periods of silence
                    await _recv(ws, "snapshot", timeout=0.5)
                state.update(pose_msg("r1", stamp=2.0, x=1.5))
                later = await _recv(ws, "snapshot")
                assert later["version"] > first["version"] and later["robots"][0]["x"] == 1.5

    asyncio.run(talk())


class StuckSocket:
    """A WebSocket whose peer never reads: every send waits for ever."""

    closed = False

    async def send_str(self, _text):
        await asyncio.sleep(3600)

    async def close(self):
        self.closed = True


def test_a_page_that_does_not_read_holds_one_snapshot_and_a_few_answers():
    async def go():
        c = Client(StuckSocket(), max_replies=4, send_timeout_s=0.2)
        for i in range(1000):
            c.offer_snapshot(f"snapshot {i}", i)
            c.offer_reply(f"answer {i}")
        assert c.snapshot == "snapshot 999" and list(c.replies) == [f"answer {i}"
                                                                    for i in range(996, 1000)]
        assert (c.dropped_snapshots, c.dropped_replies) == (999, 996)
        await asyncio.wait_for(c.pump(), 5.0)  # the first send times out: the client is closed
        assert c.ws.closed and c.sent == 0

    asyncio.run(go())


def test_a_port_in_use_is_a_setup_error():
    import socket

    from protocol.errors import SetupError

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        server = WebServer(FleetState("default"), SCENE, "127.0.0.1", s.getsockname()[1])
        with pytest.raises(SetupError, match="cannot serve on 127.0.0.1"):
            server.start()
        server.stop()
