"""Which world a robot's queued sample came from: the samples of a world that restarted are
dropped from the worker's queue, not worked through. Nothing here imports zenoh.

The robot's subscriber hears the world's samples (encoders, scans, camera frames, ticks) in the
order the world sent them, each topic's stamps never going back while one world runs. A stamp
more than ``jump_s`` behind the newest of its topic means a new world (restarted, its clock from
0): :meth:`Timeline.heard`, called as each sample arrives, numbers the worlds (0, 1, ...) and
tells which one a sample belongs to; the sample is queued with that number. The worker asks
:meth:`Timeline.take` for each sample it dequeues: a sample of a world older than the newest heard
is ``STALE`` (dropped: that world is gone, and a robot working through its backlog would answer
the new world's ticks only after it); the first sample of a newer world than the worker's is
``NEW`` (reset the robot, then take it); any other is ``TAKE``.

While one world runs nothing is dropped, however far behind the worker is: only a stamp going
back makes a new world, and only a new world makes a sample stale. Only the world's stamps
count (the robot's own acks, tasks and the map never enter here). A restart within ``jump_s``
of the old world's start is not seen here (nor by the gate, robots/gate.py): its samples are
then taken as late ones of the old world.

``heard`` runs on the subscriber's thread and ``take`` on the worker's: the newest world number
is one int, written by the first and read by the second.
"""

from __future__ import annotations

import enum


class Verdict(enum.Enum):
    TAKE = "take"
    NEW = "new"  # the first sample of a newer world: reset, then take it
    STALE = "stale"  # a sample of a world that restarted since: drop it


class Timeline:
    def __init__(self, jump_s: float) -> None:
        if not jump_s > 0:
            raise ValueError(f"the restart jump must be > 0 s, got {jump_s!r}")
        self.jump_s = jump_s
        self.world = 0  # the newest world heard (subscriber's thread)
        self._newest: dict[str, float] = {}  # per topic, its newest stamp in that world
        self._working = 0  # the world of the samples the worker takes (worker's thread)
        self.stale = 0  # samples dropped (worker's thread)

    def heard(self, topic: str, stamp: float) -> int:
        """The world a sample of ``topic`` stamped ``stamp`` belongs to, as it arrives."""
        newest = self._newest.get(topic)
        if newest is not None and stamp < newest - self.jump_s:
            self._newest = {}  # the other topics' stamps are the old world's too
            self.world += 1
            newest = None
        self._newest[topic] = stamp if newest is None else max(newest, stamp)
        return self.world

    def take(self, world: int) -> Verdict:
        """What the worker does with a dequeued sample of ``world``."""
        if world < self.world:
            self.stale += 1
            return Verdict.STALE
        if world > self._working:
            self._working = world
            return Verdict.NEW
        return Verdict.TAKE
