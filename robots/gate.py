"""Which sensor samples a robot takes, by their stamps and sequence numbers alone.

A sample is taken when it is addressed to this robot and both its sequence number and its stamp
advance on those of the last sample of its topic (so duplicates and samples overtaken by newer
ones are dropped, counted). A stamp more than ``restart_jump_s`` behind the last one of its
topic means the world restarted: the gate forgets the old timeline and says so, and the robot
resets. ``now`` is the newest stamp seen (sim time, s). A topic silent for more than ``sensor_timeout_s`` of sim
time is a fault. Nothing here imports zenoh.
"""

from __future__ import annotations

import enum
from collections import Counter

from protocol import messages as m

TOPICS = ("encoders", "scan", "camera")


class Admit(enum.Enum):
    TAKE = "take"
    DROP = "drop"
    RESTART = "restart"  # take it, after resetting: the world restarted


class SampleGate:
    def __init__(self, robot_id: str, restart_jump_s: float, sensor_timeout_s: float,
                 counters: Counter | None = None) -> None:
        self.robot_id = robot_id
        self.restart_jump_s = restart_jump_s
        self.sensor_timeout_s = sensor_timeout_s
        self.counters = Counter() if counters is None else counters
        self.now = 0.0
        self._last: dict[str, tuple[int, float]] = {}
        self.last_seen: dict[str, float | None] = dict.fromkeys(TOPICS)

    def admit(self, topic: str, msg: m.Message) -> Admit:
        if msg.robot_id != self.robot_id:
            self.counters["wrong_robot"] += 1
            return Admit.DROP
        verdict = Admit.TAKE
        last = self._last.get(topic)
        # Compared with its own topic's last stamp: a robot that fell behind takes its newest
        # camera frame ahead of older queued samples, which would look like time going back.
        if last is not None and msg.stamp < last[1] - self.restart_jump_s:
            self.restart(msg.stamp)
            verdict = Admit.RESTART
            last = None
        if last is not None and (msg.seq <= last[0] or msg.stamp < last[1]):
            self.counters["dropped_stale"] += 1
            return Admit.DROP
        self._last[topic] = (msg.seq, msg.stamp)
        if msg.stamp > self.now + 5.0 and self.now > 0.0:
            self.counters["time_jumps"] += 1
        self.now = max(self.now, msg.stamp)
        self.last_seen[topic] = msg.stamp
        return verdict

    def restart(self, stamp: float) -> None:
        """Forget the old world's timeline (its stamps and sequence numbers): the next sample of
        every topic is taken as the first; ``now`` is ``stamp``, the new world's."""
        self.counters["world_restarts"] += 1
        self._last.clear()
        self.last_seen = dict.fromkeys(TOPICS)  # the old timeline's stamps mean nothing
        self.now = stamp

    def silent(self, topic: str, now: float | None = None) -> bool:
        """True when ``topic`` was never seen or not for more than ``sensor_timeout_s``."""
        now = self.now if now is None else now
        seen = self.last_seen[topic]
        return seen is None or now - seen > self.sensor_timeout_s

    def faults(self, now: float | None = None) -> list[str]:
        """One line per silent sensor."""
        return [f"no {t} for more than {self.sensor_timeout_s:g} s"
                for t in ("scan", "camera", "encoders") if self.silent(t, now)]
