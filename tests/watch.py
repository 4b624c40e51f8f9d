"""What a running fleet publishes, with the wall time each message arrived: for tests that break
the fleet (kill a process, cut a link) and measure how long it takes to be back.

A :class:`Watch` is a client of the fleet's router; ``back(robots, t)`` says how many wall
seconds after ``t`` every one of ``robots`` published a pose and the coordinator's map (published,
or answered to ``poll_map``) had all of them alive. With ``fresh`` (the default), only a pose
stamped later than the last pose of that robot heard before ``t`` counts, and only a map stamped
later than the last map before ``t`` (the last: a restarted world's clock started again): not a message in flight at the fault, and a map whose sim
clock moved on, which takes the world's clock and every robot's acks reaching the coordinator.
Without it (a restarted world starts its clock again) any pose or map after ``t`` counts.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import defaultdict

from protocol import keys
from protocol import messages as m
from protocol.session import ErrorCounter, subscribe

FLEET = "default"
MOVED_M = 0.1


class Watch:
    """Wall times of what the fleet publishes, as a client of the router sees it."""

    def __init__(self, session) -> None:
        self.lock = threading.Lock()
        self.errors = ErrorCounter(logging.getLogger("test.faults"))
        self.poses: dict[str, list[tuple[float, float]]] = defaultdict(list)  # (wall, stamp)
        self.boxes: dict[str, list[float]] = defaultdict(list)
        self.maps: list[tuple[float, m.BoxMap]] = []
        self.clock: list[tuple[float, float]] = []
        self.session = session
        self.subs = [
            subscribe(session, keys.all_robots(FLEET, "pose"), m.RobotPose, self._on_pose,
                      self.errors),
            subscribe(session, keys.all_robots(FLEET, "boxes"), m.BoxObservations,
                      self._on_boxes, self.errors),
            subscribe(session, keys.map_(FLEET), m.BoxMap, self._on_map, self.errors),
            subscribe(session, keys.clock(FLEET), m.Clock, self._on_clock, self.errors),
        ]

    def _on_pose(self, msg, _key):
        with self.lock:
            self.poses[msg.robot_id].append((time.monotonic(), msg.stamp))

    def _on_boxes(self, msg, _key):
        with self.lock:
            self.boxes[msg.robot_id].append(time.monotonic())

    def _on_map(self, msg, _key):
        with self.lock:
            self.maps.append((time.monotonic(), msg))

    def _on_clock(self, msg, _key):
        with self.lock:
            self.clock.append((time.monotonic(), msg.stamp))

    def close(self):
        for s in self.subs:
            s.undeclare()

    # --- questions ----------------------------------------------------------------------------

    def query_map(self) -> m.BoxMap | None:
        from fleet.mapquery import query_map

        try:
            return query_map(self.session, FLEET, timeout_s=2.0)
        except Exception:
            return None

    def poll_map(self) -> m.BoxMap | None:
        """Query the coordinator's map and keep the answer with the published ones."""
        bm = self.query_map()
        if bm is not None:
            with self.lock:
                self.maps.append((time.monotonic(), bm))
        return bm

    def latest_map(self) -> m.BoxMap | None:
        with self.lock:
            return self.maps[-1][1] if self.maps else None

    def first_pose_after(self, rid: str, t: float, fresh: bool = True) -> float | None:
        with self.lock:
            seen = _last_before(((w, s) for w, s in self.poses[rid]), t)
            return next((w for w, s in self.poses[rid] if w > t and (s > seen or not fresh)),
                        None)

    def first_alive_map_after(self, rids, t: float, fresh: bool = True) -> float | None:
        with self.lock:
            seen = _last_before(((w, bm.stamp) for w, bm in self.maps), t)
            return next((w for w, bm in self.maps if w > t and (bm.stamp > seen or not fresh)
                         and set(rids) <= set(bm.robots_alive)), None)

    def back(self, rids, t: float, fresh: bool = True) -> float | None:
        """Wall seconds from ``t`` until every robot of ``rids`` published a pose and the
        coordinator's map had all of them alive (module doc); None while not yet."""
        times = [self.first_pose_after(r, t, fresh) for r in rids]
        times.append(self.first_alive_map_after(rids, t, fresh))
        return None if None in times else max(times) - t

    def waiting_back(self, rids, t: float, fresh: bool = True):
        """A condition for wait_for: polls the map, then ``back``."""
        def cond():
            self.poll_map()
            return self.back(rids, t, fresh)
        return cond

    def breakdown(self, rids, t: float, fresh: bool = True) -> str:
        """When each sign came, in seconds after ``t``."""
        parts = [(f"{r} pose", self.first_pose_after(r, t, fresh)) for r in rids]
        parts.append(("map with all alive", self.first_alive_map_after(rids, t, fresh)))
        return ", ".join(f"{what} {'-' if w is None else f'{w - t:.2f}'}" for what, w in parts)

    def stale_poses(self, rid: str, t: float) -> int:
        """How many poses of ``rid`` heard after ``t`` were stamped at or before the last one
        heard before ``t`` (a robot republishing an old estimate, or another timeline's)."""
        with self.lock:
            seen = _last_before(((w, s) for w, s in self.poses[rid]), t)
            return sum(w > t and s <= seen for w, s in self.poses[rid])

    def poses_between(self, rid: str, t0: float, t1: float) -> int:
        with self.lock:
            return sum(t0 < w <= t1 for w, _ in self.poses[rid])

    def clock_advance(self, t0: float, t1: float) -> float:
        with self.lock:
            stamps = [s for w, s in self.clock if t0 < w <= t1]
        return max(stamps) - min(stamps) if stamps else 0.0


def _last_before(pairs, t: float) -> float:
    """The stamp of the last (wall, stamp) pair at or before wall time ``t``; -inf if none."""
    last = float("-inf")
    for w, s in pairs:
        if w <= t:
            last = s
    return last


def wait_for(cond, timeout, what, poll=0.05):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = cond()
        if v is not None and v is not False:
            return v
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def confirmed(bm: m.BoxMap | None) -> dict[str, tuple[float, float]]:
    return {b.box_id: (b.pose.x, b.pose.y) for b in (bm.boxes if bm else ())
            if b.state == "confirmed"}


def check_boxes_kept(watch: Watch, before: dict[str, tuple[float, float]], what: str) -> None:
    """Every box confirmed before a fault is in the coordinator's map, within MOVED_M of where
    it was."""
    def kept():
        bm = watch.query_map()
        if bm is None:
            return None
        now = {b.box_id: (b.pose.x, b.pose.y) for b in bm.boxes}
        return now if set(before) <= set(now) else None

    now = wait_for(kept, 10, f"every confirmed box of before the {what} in the map")
    for bid, (x, y) in before.items():
        assert math.hypot(now[bid][0] - x, now[bid][1] - y) < MOVED_M, (what, bid, before[bid],
                                                                       now[bid])
