"""Each robot's localisation state over a run, from the ``localisation`` of its RobotPose stream.

Per robot: the state last published, the simulation seconds spent in each state seen, and how
many times it went into ``lost``. A state holds from the stamp of the pose that published it to
the stamp of the next pose (zero-order hold), so the time between two consecutive poses counts
for the earlier one's state. A pose stamped no later than the newest one seen adds no time and
changes nothing (a duplicate or a reorder); one more than :data:`RESTART_S` older starts a new
timeline (the world restarted) without counting the jump back. Times in seconds of sim time.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

from protocol.messages import LOCALISATION_STATES

RESTART_S = 1.0  # a pose this much older than the newest seen: a new timeline
SETTLED = ("tracking", "dead_reckoning")  # states the progress line does not call out


@dataclass
class RobotLocalisation:
    state: str | None = None  # the state last published (None: no pose yet)
    stamp: float = 0.0  # the stamp of the newest pose
    time_s: dict[str, float] = field(default_factory=lambda: defaultdict(float))
    lost_count: int = 0

    def add(self, stamp: float, state: str) -> None:
        if self.state is not None:
            if stamp < self.stamp - RESTART_S:
                self.stamp = stamp  # the world restarted: nothing to count across the jump
            elif stamp <= self.stamp:
                return  # a duplicate or a reorder
            else:
                self.time_s[self.state] += stamp - self.stamp
        if state == "lost" and self.state != "lost":
            self.lost_count += 1
        self.state, self.stamp = state, stamp
        self.time_s.setdefault(state, 0.0)  # a state seen is listed, even for no time yet

    def as_dict(self) -> dict:
        return {"localisation": self.state,
                "localisation_time_s": {s: round(self.time_s[s], 3) for s in LOCALISATION_STATES
                                        if s in self.time_s},
                "lost_count": self.lost_count}


class LocalisationLog:
    def __init__(self) -> None:
        self.robots: dict[str, RobotLocalisation] = defaultdict(RobotLocalisation)

    def add(self, stamp: float, robot_id: str, state: str) -> None:
        self.robots[robot_id].add(stamp, state)

    def report(self, robot_id: str) -> dict:
        r = self.robots.get(robot_id)
        return (r or RobotLocalisation()).as_dict()

    def unsettled(self) -> dict[str, int]:
        """How many robots are now in each state other than tracking and dead reckoning."""
        out: dict[str, int] = {}
        for s in LOCALISATION_STATES:
            n = sum(r.state == s for r in self.robots.values())
            if n and s not in SETTLED:
                out[s] = n
        return out
