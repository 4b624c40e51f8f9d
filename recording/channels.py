"""The channels of a boxpush recording, in one foxglove Context: raw per Zenoh key, and derived.

**Raw channels.** One per Zenoh key, created at the key's first sample: topic the key itself
(``boxpush/default/robots/r1/scan``), message encoding ``msgpack``, each message the payload's
bytes exactly as they came. Its schema (encoding ``jsonschema``, data from
recording/jsonschema.py) is named after the boxpush schema the key carries
(protocol/keys.py kind -> message: ``boxpush.Scan`` on ``.../scan``); a key that is not a
boxpush key takes the schema its first payload names, and one whose first payload names none
gets :data:`ANY_SCHEMA` (``boxpush.Any``, a JSON Schema that accepts anything). Every payload
goes on its key's channel, whether or not it decodes: one that does not (recording/header.py:
not a msgpack map with a known schema, accepted version, stamp and seq; or another schema than
its key carries) is recorded all the same and counted in :attr:`Counts.malformed`.

**Log time** is sim time in ns: the payload's ``stamp``; for a payload without a valid header,
the newest stamp seen so far on any key.

**Derived channels** (recording/derive.py: ``/robots/<id>/pose``, ``/map/boxes``, ``/tf``, ...)
carry Foxglove's protobuf schemas through the SDK's typed channels, one per topic, created at
their first message. A message is decoded and derived only when its first derived topic has a
sink (``has_sinks()``): a viewer with nobody watching, or a recording with derived channels
filtered out, does not pay for it. Each key's messages are derived at most ``derived_hz``
times per sim second (the world's truth comes at 50 Hz; a view needs far fewer), camera frames
at most ``camera_hz`` (JPEG encoding costs ~0.4 ms a frame; 0: never); 0 for ``derived_hz``
means every message. The raw messages are all recorded.

Zenoh-free: :meth:`Channels.record` takes a key and payload bytes (the recorder's callback).
"""

from __future__ import annotations

import json
import logging
import threading
from collections import Counter
from dataclasses import dataclass, field

import foxglove
from foxglove import channels as fc
from foxglove import messages as fm

from protocol import codec, keys
from protocol import messages as m

from .derive import (DERIVED_KINDS, GOALS, MAP_BOXES, TRUTH, Derived, Deriver,
                     stamp_ns, topic_of)
from .header import BadHeader, read_header
from .jsonschema import DRAFT, schema_bytes

log = logging.getLogger("boxpush.record")

ANY_SCHEMA = "boxpush.Any"
ANY_SCHEMA_DATA = json.dumps({
    "$schema": DRAFT, "title": ANY_SCHEMA,
    "description": "a key that is not a boxpush key, whose first payload named no boxpush "
                   "schema: any msgpack value"}).encode()
MESSAGE_ENCODING = "msgpack"

# protocol/keys.py kinds -> the message each carries (the liveliness kind "alive" carries none)
KIND_SCHEMA: dict[str, str] = {
    "clock": m.Clock.SCHEMA, "tick": m.Clock.SCHEMA, "truth": m.Truth.SCHEMA,
    "teleport": m.Teleport.SCHEMA, "encoders": m.Encoders.SCHEMA, "scan": m.Scan.SCHEMA,
    "camera": m.CameraFrame.SCHEMA, "cmd": m.WheelCommand.SCHEMA, "pose": m.RobotPose.SCHEMA,
    "boxes": m.BoxObservations.SCHEMA, "status": m.RobotStatus.SCHEMA,
    "ack": m.SensorAck.SCHEMA, "task": m.TaskProgress.SCHEMA, "map": m.BoxMap.SCHEMA,
    "map_box": m.FusedBox.SCHEMA, "goal": m.Goal.SCHEMA, "goal_status": m.GoalStatus.SCHEMA,
    "task_order": m.Task.SCHEMA,
}

TYPED_CHANNELS = {
    fm.PoseInFrame: fc.PoseInFrameChannel, fm.LaserScan: fc.LaserScanChannel,
    fm.CompressedImage: fc.CompressedImageChannel, fm.SceneUpdate: fc.SceneUpdateChannel,
    fm.FrameTransform: fc.FrameTransformChannel,
}


def key_schema(key: str) -> str | None:
    """The boxpush schema a key carries, None for a key that is not a boxpush message key."""
    try:
        return KIND_SCHEMA.get(keys.parse(key).kind)
    except keys.KeyError_:
        return None


def is_raw_topic(topic: str) -> bool:
    """Raw channels are named by their Zenoh key (no leading slash); derived topics start
    with '/'."""
    return not topic.startswith("/")


@dataclass
class Counts:
    """What a recording holds so far (updated from Zenoh callbacks; read for reports)."""

    by_schema: Counter = field(default_factory=Counter)  # valid headers, by schema
    malformed: Counter = field(default_factory=Counter)  # by key's schema (or key kind)
    derived: Counter = field(default_factory=Counter)  # derived messages, by topic kind
    derive_failed: int = 0  # payloads whose header was valid but whose fields did not decode
    deletes: int = 0  # Zenoh deletes (not recorded raw; a map box's becomes a deletion)
    bytes: int = 0  # raw payload bytes
    first_stamp: float | None = None
    last_stamp: float | None = None  # the newest sim time seen

    @property
    def messages(self) -> int:
        return sum(self.by_schema.values()) + sum(self.malformed.values())

    def as_dict(self) -> dict:
        return {"messages": self.messages, "by_schema": dict(sorted(self.by_schema.items())),
                "malformed": sum(self.malformed.values()),
                "malformed_by_key_schema": dict(sorted(self.malformed.items())),
                "derived": dict(sorted(self.derived.items())), "derive_failed": self.derive_failed,
                "deletes": self.deletes, "bytes": self.bytes, "first_stamp_s": self.first_stamp,
                "last_stamp_s": self.last_stamp}


@dataclass
class _Key:
    channel: foxglove.Channel
    schema: str | None  # what the key carries (None: not a boxpush message key)
    kind: str | None
    derive: bool  # a kind recording/derive.py turns into something


@dataclass
class _Pace:
    period_s: float = 0.0  # least sim time between two messages derived (0: every one)
    next_s: float = -1.0  # sim time from which the next message is derived
    topic: str | None = None  # the first derived topic of the key's messages


def first_topic(kind: str | None, ident: str | None) -> str | None:
    """The derived topic whose sinks decide whether a key's messages are derived."""
    if kind in ("pose", "scan", "camera"):
        return topic_of(ident, kind)
    return {"map": MAP_BOXES, "map_box": MAP_BOXES, "goal": GOALS, "goal_status": GOALS,
            "truth": TRUTH}.get(kind)


class Views:
    """The derived channels in ``context``: decoded boxpush messages in, Foxglove messages out
    on typed channels (one per topic, created at its first message), rate-limited per key.

    :meth:`wants` says whether a key's next message is worth decoding (its first derived topic
    has a sink, and the key's rate allows); :meth:`log` derives and logs one decoded message;
    :meth:`deleted` a Zenoh delete. The recorder (:class:`Channels`) and the live Foxglove server
    of ``boxpush view`` (viewer/foxglove_sink.py) both use one."""

    def __init__(self, context: foxglove.Context, *, derived_hz: float = 10.0,
                 camera_hz: float = 2.0, counts: "Counts | None" = None) -> None:
        self.context = context
        self.period_s = 1.0 / derived_hz if derived_hz > 0 else 0.0
        self.camera_period_s = 1.0 / camera_hz if camera_hz > 0 else None
        self.deriver = Deriver(images=self.camera_period_s is not None)
        self.counts = counts if counts is not None else Counts()
        self._pace: dict[str, _Pace] = {}
        self._channels: dict[str, object] = {}
        self._lock = threading.Lock()

    def derives(self, kind: str | None) -> bool:
        """Whether messages of this key kind become anything."""
        return kind in DERIVED_KINDS and not (kind == "camera" and self.camera_period_s is None)

    def _pace_of(self, key: str) -> _Pace:
        p = self._pace.get(key)
        if p is None:
            try:
                k = keys.parse(key)
                kind, ident = k.kind, k.ident
            except keys.KeyError_:
                kind = ident = None
            period = self.camera_period_s if kind == "camera" else self.period_s
            p = self._pace[key] = _Pace(period or 0.0, -1.0, first_topic(kind, ident))
        return p

    def wants(self, key: str, stamp: float) -> bool:
        """Whether this key's message stamped ``stamp`` is worth decoding and deriving."""
        p = self._pace_of(key)
        if p.next_s - 2 * p.period_s <= stamp < p.next_s:  # (a clock gone back: derive)
            return False
        ch = self._channels.get(p.topic)
        return True if ch is None else ch.has_sinks()

    def log(self, key: str, msg: m.Message, paced: bool = True) -> None:
        """Derive ``msg`` (decoded, from ``key``) and log what it gives, if :meth:`wants` it
        (``paced=False``: whatever the key's rate, e.g. the newest map again for a viewer that
        just subscribed)."""
        if paced:
            if not self.wants(key, msg.stamp):
                return
            pace = self._pace[key]
            pace.next_s = msg.stamp + pace.period_s - 1e-6  # 1 us of slack: 0.1 s apart
        try:
            out = self.deriver.derive(key, msg)
        except Exception as e:  # a drawing bug must not stop the stream: counted, logged
            self.counts.derive_failed += 1
            if self.counts.derive_failed <= 3:
                log.exception("deriving from %s failed: %s", key, e)
            return
        self._log(out)

    def deleted(self, key: str, stamp: float) -> None:
        """A Zenoh delete on ``key`` (a map box's becomes a deletion on /map/boxes)."""
        self._log(self.deriver.deleted(key, stamp))

    def _log(self, out: list[Derived]) -> None:
        for d in out:
            ch = self._channels.get(d.topic)
            if ch is None:
                with self._lock:
                    ch = self._channels.get(d.topic)
                    if ch is None:
                        ch = self._channels[d.topic] = TYPED_CHANNELS[type(d.message)](
                            d.topic, context=self.context)
            ch.log(d.message, log_time=d.log_time_ns)
            self.counts.derived[d.topic.rsplit("/", 1)[-1]] += 1

    @property
    def topics(self) -> list[str]:
        return sorted(self._channels)

    def close(self) -> None:
        for ch in list(self._channels.values()):
            try:
                ch.close()
            except Exception:
                pass


class Channels:
    """Raw and derived channels in ``context``; :meth:`record` logs one sample."""

    def __init__(self, context: foxglove.Context, *, derive: bool = True,
                 derived_hz: float = 10.0, camera_hz: float = 2.0) -> None:
        self.context = context
        self.derive = derive
        self.counts = Counts()
        self.views = Views(context, derived_hz=derived_hz, camera_hz=camera_hz,
                           counts=self.counts)
        self._keys: dict[str, _Key] = {}
        self._lock = threading.Lock()

    @property
    def n_keys(self) -> int:
        """Keys (raw channels) so far."""
        return len(self._keys)

    # --- raw --------------------------------------------------------------------------------

    def _raw(self, key: str, named: str | None) -> _Key:
        with self._lock:
            k = self._keys.get(key)
            if k is not None:
                return k
            try:
                kind = keys.parse(key).kind
            except keys.KeyError_:
                kind = None
            carried = KIND_SCHEMA.get(kind) if kind else None
            name = carried or named or ANY_SCHEMA
            data = schema_bytes(name) if name != ANY_SCHEMA else ANY_SCHEMA_DATA
            ch = foxglove.Channel(key, schema=foxglove.Schema(name=name, encoding="jsonschema",
                                                              data=data),
                                  message_encoding=MESSAGE_ENCODING, context=self.context)
            k = self._keys[key] = _Key(ch, carried, kind, self.views.derives(kind))
            return k

    def record(self, key: str, payload: bytes) -> None:
        """Log one payload on its key's channel (and its derived messages)."""
        c = self.counts
        try:
            h = read_header(payload)
        except BadHeader as e:
            h, why = None, str(e)
        k = self._keys.get(key) or self._raw(key, h.schema if h is not None else None)
        if h is not None and k.schema is not None and h.schema != k.schema:
            h, why = None, f"{h.schema} on a key that carries {k.schema}"
        if h is None:
            c.malformed[k.schema or k.kind or "other"] += 1
            t = c.last_stamp or 0.0
            self._log_error(key, why)
        else:
            t = h.stamp
            c.by_schema[h.schema] += 1
            if c.last_stamp is None or t > c.last_stamp:
                c.last_stamp = t
            if c.first_stamp is None or t < c.first_stamp:
                c.first_stamp = t
        c.bytes += len(payload)
        k.channel.log(payload, log_time=stamp_ns(t))
        if h is not None and k.derive and self.derive:
            self._derive(key, payload, h.stamp)

    def deleted(self, key: str) -> None:
        """A Zenoh delete on ``key``: counted; a map box's is a deletion on /map/boxes."""
        self.counts.deletes += 1
        if self.derive:
            self.views.deleted(key, self.counts.last_stamp or 0.0)

    def _log_error(self, key: str, why: str) -> None:
        n = sum(self.counts.malformed.values())
        if n <= 3 or n % 1000 == 0:
            log.warning("payload on %s does not decode (%d so far), recorded raw: %s", key, n,
                        why)

    # --- derived ----------------------------------------------------------------------------

    def _derive(self, key: str, payload: bytes, stamp: float) -> None:
        if not self.views.wants(key, stamp):
            return
        try:
            msg = codec.decode(payload)
        except codec.DecodeError as e:
            self.counts.derive_failed += 1
            if self.counts.derive_failed <= 3:
                log.warning("payload on %s has a valid header but does not decode: %s", key, e)
            return
        self.views.log(key, msg)

    def close(self) -> None:
        self.views.close()
        for ch in [k.channel for k in self._keys.values()]:
            try:
                ch.close()
            except Exception:
                pass
