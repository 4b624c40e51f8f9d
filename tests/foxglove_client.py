"""A minimal client of the Foxglove WebSocket protocol, for tests of `boxpush view --foxglove`.

It speaks the protocol itself (the ``websockets`` library, JSON text frames and binary message
frames), not through the server's SDK, and decodes payloads with the protobuf classes of
``foxglove_schemas_protobuf``: a check of the server from the outside, as Foxglove sees it.

Protocol: the server sends ``serverInfo`` and ``advertise`` (channels: id, topic, encoding,
schemaName, schema); the client sends ``subscribe`` with its own subscription ids; the server
then sends binary frames ``0x01 | u32 subscription id | u64 log time ns | payload``.
"""

from __future__ import annotations

import asyncio
import importlib
import json
import struct
import time

import websockets

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 0x01


def protobuf_class(schema_name: str):
    """The protobuf message class of a Foxglove schema (``foxglove.PoseInFrame``)."""
    short = schema_name.split(".", 1)[1]
    module = importlib.import_module(f"foxglove_schemas_protobuf.{short}_pb2")
    return getattr(module, short)


async def _first_messages(url: str, topics: list[str], timeout_s: float) -> dict:
    deadline = time.monotonic() + timeout_s
    out: dict[str, tuple[dict, int, object]] = {}
    async with websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=None) as ws:
        channels: dict[str, dict] = {}
        subs: dict[int, dict] = {}
        while len(out) < len(topics):
            left = deadline - time.monotonic()
            if left <= 0:
                break
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=left)
            except asyncio.TimeoutError:
                break
            if isinstance(frame, str):
                doc = json.loads(frame)
                if doc.get("op") != "advertise":
                    continue
                new = []
                for ch in doc["channels"]:
                    channels[ch["topic"]] = ch
                    if ch["topic"] in topics and all(s["id"] != ch["id"] for s in subs.values()):
                        sid = len(subs) + 1
                        subs[sid] = ch
                        new.append({"id": sid, "channelId": ch["id"]})
                if new:
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
            elif frame and frame[0] == MESSAGE_DATA:
                sid, log_time = struct.unpack_from("<IQ", frame, 1)
                ch = subs.get(sid)
                if ch is None or ch["topic"] in out:
                    continue
                msg = protobuf_class(ch["schemaName"])()
                msg.ParseFromString(bytes(frame[13:]))
                out[ch["topic"]] = (ch, log_time, msg)
    return {"channels": channels, "messages": out}


def first_messages(url: str, topics: list[str], timeout_s: float = 20.0) -> dict:
    """Subscribe to ``topics`` as they are advertised and return the first message of each:
    ``{"channels": {topic: advert}, "messages": {topic: (advert, log_time_ns, protobuf)}}``."""
    return asyncio.run(_first_messages(url, topics, timeout_s))
