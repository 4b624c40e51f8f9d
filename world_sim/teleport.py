"""Scheduled kidnaps (tests only): teleports applied at a fixed sim time, so runs stay repeatable.

A :class:`Teleport` puts robot ``robot_id`` at ``pose`` ``[x, y, theta]`` (map, m and rad) at
the first physics step at or after ``at_s`` (sim seconds): right after that step, before its
samples are taken, so every sample and truth stamped at or after ``at_s`` (to half a step) sees
the new pose, and none before it does. One whose ``at_s`` has passed is applied after the next
step. :class:`TeleportQueue` holds them until they are due; the world applies them with
:meth:`world_sim.world.World.teleport`, which may still refuse one (a pose not free at that
time). No zenoh, no clock reads: the in-process runs and the world node share it.

Example::

    q = TeleportQueue(step_s=0.01)
    q.push(Teleport(at_s=150.0, robot_id="r5", pose=(7.0, 3.0, 1.0)))
    for tp in q.due(world.time):       # after each world.step()
        world.teleport(tp.robot_id, tp.pose)
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Teleport:
    """Robot ``robot_id`` to ``pose`` (map) at the first step at or after ``at_s``."""

    at_s: float
    robot_id: str
    pose: tuple[float, float, float]

    def __post_init__(self) -> None:
        if not (isinstance(self.at_s, (int, float)) and math.isfinite(self.at_s)):
            raise ValueError(f"teleport {self.robot_id!r}: at_s must be a finite time in s, "
                             f"got {self.at_s!r}")
        try:
            pose = tuple(float(v) for v in self.pose)
        except (TypeError, ValueError):
            pose = ()
        if len(pose) != 3 or not all(math.isfinite(v) for v in pose):
            raise ValueError(f"teleport {self.robot_id!r}: the pose must be three finite "
                             f"numbers (x, y, theta), got {self.pose!r}")
        object.__setattr__(self, "pose", pose)

    @classmethod
    def of(cls, item) -> "Teleport":
        """A Teleport as given, or one from an ``(at_s, robot_id, pose)`` tuple."""
        if isinstance(item, cls):
            return item
        try:
            at_s, robot_id, pose = item
        except (TypeError, ValueError):
            raise ValueError(f"a teleport is (at_s, robot_id, (x, y, theta)), got {item!r}") \
                from None
        return cls(at_s, robot_id, pose)


class TeleportQueue:
    """Teleports waiting for their time, released in ``(at_s, arrival)`` order."""

    def __init__(self, step_s: float) -> None:
        self._tol = step_s / 2
        self._heap: list[tuple[float, int, Teleport]] = []
        self._count = itertools.count()

    def __len__(self) -> int:
        return len(self._heap)

    def push(self, tp: Teleport) -> None:
        heapq.heappush(self._heap, (tp.at_s, next(self._count), tp))

    def due(self, t: float) -> list[Teleport]:
        """The teleports due at sim time ``t`` (the time after the step just taken)."""
        out = []
        while self._heap and self._heap[0][0] <= t + self._tol:
            out.append(heapq.heappop(self._heap)[2])
        return out
