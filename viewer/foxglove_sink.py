"""``boxpush view --foxglove``: the fleet live in Foxglove, over the Foxglove WebSocket protocol.

A :class:`FoxgloveSink` is one more sink of the view's decoded stream (viewer/view.py). It runs
the Foxglove SDK's WebSocket server in a context of its own and logs on it the same derived
channels a recording carries (recording/channels.py :class:`~recording.channels.Views`,
recording/derive.py: ``/robots/<id>/pose``, ``/robots/<id>/covariance``, ``/robots/<id>/scan``,
``/robots/<id>/camera``, ``/map/boxes``, ``/goals``, ``/truth``, ``/tf``), with the sim time
as log time. The raw msgpack channels of a recording are not served: Foxglove does not decode
msgpack.

A message is derived only while a Foxglove client subscribes to its channel (a channel exists,
and is advertised, from its first message on): with nobody watching, camera frames are never
JPEG-encoded. The map and the goals change rarely, so when a client subscribes, the newest map
and goal statuses are logged again with the next message that comes (a late client sees them at
once, not at the next change).
"""

from __future__ import annotations

import logging
import threading

import foxglove

from protocol import keys
from protocol import messages as m
from protocol.errors import SetupError
from recording.channels import Views
from recording.derive import GOALS, MAP_BOXES

log = logging.getLogger("boxpush.view")

LATCHED_TOPICS = (MAP_BOXES, GOALS)


class _Listener(foxglove.ServerListener):
    def __init__(self, on_subscribe) -> None:
        self._on_subscribe = on_subscribe

    def on_subscribe(self, client, channel) -> None:
        self._on_subscribe(channel.topic)


class FoxgloveSink:
    """The Foxglove WebSocket server on ``host:port``, fed by the view's stream."""

    def __init__(self, host: str, port: int, fleet: str, *, derived_hz: float = 10.0,
                 camera_hz: float = 10.0) -> None:
        self.context = foxglove.Context()
        self.views = Views(self.context, derived_hz=derived_hz, camera_hz=camera_hz)
        self._lock = threading.Lock()
        self._latest: dict[str, tuple[str, m.Message]] = {}  # latched: key -> (key, message)
        self._relatch = False
        self._last_stamp = 0.0
        self.host = host
        try:
            self.server = foxglove.start_server(
                name=f"boxpush {fleet}", host=host, port=port, context=self.context,
                server_listener=_Listener(self._subscribed))
        except RuntimeError as e:
            raise SetupError(f"--foxglove {host}:{port}: {e}") from None
        self.port = self.server.port

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _subscribed(self, topic: str) -> None:
        if topic in LATCHED_TOPICS:
            self._relatch = True

    def on_message(self, msg: m.Message, key: str) -> None:
        self._last_stamp = max(self._last_stamp, msg.stamp)
        if isinstance(msg, (m.BoxMap, m.GoalStatus)):
            with self._lock:
                self._latest[key] = (key, msg)
        if self._relatch:
            self._relatch = False
            with self._lock:
                latched = list(self._latest.values())
            for k, old in latched:
                self.views.log(k, old, paced=False)
        self.views.log(key, msg)

    def on_delete(self, key: str) -> None:
        try:
            parsed = keys.parse(key)
        except keys.KeyError_:
            return
        if parsed.kind == "map_box":
            with self._lock:
                self._latest.pop(key, None)
            self.views.deleted(key, self._last_stamp)

    def on_rejected(self, key: str, schema: str, err: Exception) -> None:
        pass  # the feed counts and logs it

    def close(self) -> None:
        try:
            self.server.stop()
        finally:
            self.views.close()
