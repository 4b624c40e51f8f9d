"""Observation batches into the core in stamp order, whatever order the network delivered them.

Each robot acks (SensorAck) the newest world clock it has fully processed, after publishing the
observations it made up to it; from one robot, Zenoh delivers in order. So once every robot
that acks has acked ``w`` (the watermark), every batch stamped ``<= w`` is in, and they can be
released sorted by ``(stamp, robot_id, seq)``: the map no longer depends on which robot's
message happened to arrive first. A robot whose liveliness token goes away no longer holds the
watermark; nor does one whose acks stop for ``hold_timeout_s`` wall seconds (it is hung or cut
off; it holds again once it acks). With no robot acking, batches pass at once.

No zenoh and no clock reads here: the node passes wall times in.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field

from protocol import messages as msgs


@dataclass
class _Robot:
    alive: bool = True
    stamp: float = -math.inf
    seq: int = -1
    heard_wall: float = -math.inf


@dataclass
class ObservationOrder:
    hold_timeout_s: float = 2.0
    robots: dict[str, _Robot] = field(default_factory=dict)
    _heap: list = field(default_factory=list)
    _n: int = 0

    def ack(self, robot_id: str, seq: int, stamp: float, now_wall: float) -> None:
        r = self.robots.setdefault(robot_id, _Robot())
        if seq <= r.seq and seq != 0:  # an old ack (0: a restarted robot starts again)
            return
        r.alive, r.seq, r.stamp, r.heard_wall = True, seq, stamp, now_wall

    def alive(self, robot_id: str, up: bool) -> None:
        if robot_id in self.robots:
            self.robots[robot_id].alive = up
            if not up:
                del self.robots[robot_id]

    def push(self, batch: msgs.BoxObservations) -> None:
        self._n += 1
        heapq.heappush(self._heap, (batch.stamp, batch.robot_id, batch.seq, self._n, batch))

    def watermark(self, now_wall: float) -> float:
        """Every batch stamped at or before this is in (``inf`` when no robot holds it)."""
        held = [r.stamp for r in self.robots.values()
                if r.alive and now_wall - r.heard_wall < self.hold_timeout_s]
        return min(held, default=math.inf)

    def release(self, now_wall: float) -> list[msgs.BoxObservations]:
        """The batches that can go to the core now, oldest first."""
        w = self.watermark(now_wall)
        out = []
        while self._heap and self._heap[0][0] <= w:
            out.append(heapq.heappop(self._heap)[-1])
        return out

    def drop_after(self, stamp_s: float) -> int:
        """Forget the held batches stamped after ``stamp_s`` (observations of a world that has
        since restarted at ``stamp_s``); returns how many."""
        keep = [e for e in self._heap if e[0] <= stamp_s]
        n = len(self._heap) - len(keep)
        if n:
            heapq.heapify(keep)
            self._heap = keep
        return n

    @property
    def pending(self) -> int:
        return len(self._heap)
