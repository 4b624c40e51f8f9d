"""The fleet as a viewer sees it, updated from decoded messages (no Zenoh here).

:class:`FleetState` takes every decoded boxpush message (``update(msg)``) and a map box's
retirement (``remove_box(box_id)``) and keeps:

* robots: the last published pose (map frame, m and rad) with its 2x2 position covariance
  (m^2) and heading sigma (rad), the localisation state, the behaviour state (RobotStatus) and
  the task phase, goal and box (TaskProgress); a robot the map lists in ``robots_gone`` is
  marked gone;
* map boxes: pose, size (0 x 0: no robot reported one), 2x2 position covariance and heading
  sigma, track state (tentative, confirmed, stale), face colours seen, whether they fixed the
  heading, contributing robots;
* goals: target pose (map), tolerances, state, box, team, errors, reason (a Goal gives the target
  before the dispatcher's first GoalStatus; a GoalStatus then wins);
* each robot's latest Scan and CameraFrame, kept for :meth:`scan_points` and :meth:`camera`
  (they are never part of a snapshot: a client asks for them);
* counts: messages taken per schema, payloads rejected per kind.

:meth:`snapshot` is a JSON-able dict of all but the scans and images; :attr:`version` grows on
every change a snapshot shows, so a server sends one only when something changed. The title is
``boxpush <fleet>: <N> robots, <M> boxes``: N robots with a pose that have not left, M boxes in
the map (every track, whatever its state).

A map box is kept from whichever of ``map`` (BoxMap) and ``map/boxes/<id>`` (FusedBox) is
newer by stamp: a BoxMap drops the boxes it no longer lists unless a FusedBox newer than the
map brought them.

Every method takes the one lock, so Zenoh callback threads and a server thread may call them
concurrently; each call is short (no I/O, no encoding of images).
"""

from __future__ import annotations

import math
import threading
from collections import Counter, deque
from dataclasses import dataclass

import numpy as np

from protocol import messages as m
from protocol.frames import compose, transform_points

POSE_HISTORY = 32  # poses kept per robot to place a scan (10 Hz: about 3 s)


def title(fleet: str, n_robots: int, n_boxes: int) -> str:
    """The page's title: ``boxpush <fleet>: <N> robots, <M> boxes``."""
    return f"boxpush {fleet}: {n_robots} robots, {n_boxes} boxes"


def _r(v: float, nd: int = 4) -> float:
    return round(float(v), nd)


def _cov2(P: np.ndarray) -> list[list[float]]:
    """The 2x2 position block of a 3x3 (x, y, theta) covariance, as nested lists (m^2)."""
    return [[float(P[0, 0]), float(P[0, 1])], [float(P[1, 0]), float(P[1, 1])]]


def _sigma_theta(P: np.ndarray) -> float:
    return math.sqrt(max(0.0, float(P[2, 2])))


@dataclass
class RobotView:
    """What the viewer knows of one robot; any part may still be missing."""

    robot_id: str
    pose: m.RobotPose | None = None
    status: m.RobotStatus | None = None
    task: m.TaskProgress | None = None
    gone: bool = False

    def as_dict(self) -> dict:
        d: dict = {"id": self.robot_id, "gone": self.gone, "has_pose": self.pose is not None}
        if self.pose is not None:
            p = self.pose.pose
            d.update(stamp=_r(self.pose.stamp), x=_r(p.x), y=_r(p.y), theta=_r(p.theta),
                     cov_xy=_cov2(p.covariance), sigma_theta_rad=_sigma_theta(p.covariance),
                     localisation=self.pose.localisation,
                     linear_m_s=_r(self.pose.linear_m_s), angular_rad_s=_r(self.pose.angular_rad_s))
        if self.status is not None:
            s = self.status
            d.update(behaviour=s.state, sensors_ok=s.sensors_ok, faults=list(s.faults),
                     lag_s=_r(s.lag_s))
        if self.task is not None:
            t = self.task
            d.update(phase=t.phase, goal_id=t.goal_id, box_id=t.box_id, task_reason=t.reason,
                     ready=t.ready)
        return d


def box_dict(b: m.FusedBox) -> dict:
    p = b.pose
    return {"id": b.box_id, "stamp": _r(b.stamp), "x": _r(p.x), "y": _r(p.y), "theta": _r(p.theta),
            "cov_xy": _cov2(p.covariance), "sigma_theta_rad": _sigma_theta(p.covariance),
            "state": b.state, "length_m": _r(b.size.length_m), "width_m": _r(b.size.width_m),
            "box_type": b.size.box_type, "faces": list(b.faces), "heading_known": b.heading_known,
            "robots": list(b.robots), "n_observations": b.n_observations}


@dataclass
class GoalView:
    goal: m.Goal | None = None
    status: m.GoalStatus | None = None

    def as_dict(self, goal_id: str) -> dict:
        g, s = self.goal, self.status
        src = s if s is not None else g
        d = {"id": goal_id, "x": _r(src.pose.x), "y": _r(src.pose.y), "theta": _r(src.pose.theta),
             "tolerance_m": src.tolerance_m, "tolerance_deg": src.tolerance_deg}
        if s is not None:
            d.update(state=s.state, box_id=s.box_id, robots=list(s.robots), reason=s.reason,
                     error_m=_r(s.error_m), heading_error_deg=_r(s.heading_error_deg, 2),
                     delivered_s=_r(s.delivered_s, 2), needs_robots=s.needs_robots)
        else:  # put, not answered yet
            d.update(state="put", box_id=g.box_id, robots=[], reason="", error_m=0.0,
                     heading_error_deg=0.0, delivered_s=0.0, needs_robots=0)
        return d


class FleetState:
    """See the module docstring. ``fleet`` names the fleet in the title."""

    def __init__(self, fleet: str, pose_history: int = POSE_HISTORY) -> None:
        self.fleet = fleet
        self._lock = threading.Lock()
        self._robots: dict[str, RobotView] = {}
        self._poses: dict[str, deque[m.RobotPose]] = {}
        self._pose_history = pose_history
        self._boxes: dict[str, m.FusedBox] = {}
        self._map_stamp = -1.0
        self._goals: dict[str, GoalView] = {}
        self._scans: dict[str, m.Scan] = {}
        self._cameras: dict[str, m.CameraFrame] = {}
        self._sim_time = 0.0
        self._taken: Counter[str] = Counter()
        self._rejected: Counter[str] = Counter()
        self._version = 0

    # --- input ----------------------------------------------------------------------------

    def update(self, msg: m.Message) -> bool:
        """Take one decoded message; True if a snapshot would now differ."""
        with self._lock:
            self._taken[msg.SCHEMA] += 1
            changed = self._take(msg)
            if changed:
                self._version += 1
            return changed

    def remove_box(self, box_id: str) -> bool:
        """A map box retired (a delete on ``map/boxes/<id>``); True if it was there."""
        with self._lock:
            if self._boxes.pop(box_id, None) is None:
                return False
            self._version += 1
            return True

    def note_rejected(self, what: str) -> None:
        """Count a payload that did not decode (``what``: its schema or key kind)."""
        with self._lock:
            self._rejected[what] += 1

    def _robot(self, rid: str) -> RobotView:
        r = self._robots.get(rid)
        if r is None:
            r = self._robots[rid] = RobotView(rid)
        return r

    def _take(self, msg: m.Message) -> bool:
        if isinstance(msg, m.Clock):
            if msg.stamp > self._sim_time:
                self._sim_time = msg.stamp
                return True
            return False
        if isinstance(msg, m.RobotPose):
            self._robot(msg.robot_id).pose = msg
            self._poses.setdefault(msg.robot_id, deque(maxlen=self._pose_history)).append(msg)
            return True
        if isinstance(msg, m.RobotStatus):
            self._robot(msg.robot_id).status = msg
            return True
        if isinstance(msg, m.TaskProgress):
            self._robot(msg.robot_id).task = msg
            return True
        if isinstance(msg, m.FusedBox):
            old = self._boxes.get(msg.box_id)
            if old is not None and old.stamp > msg.stamp:
                return False
            self._boxes[msg.box_id] = msg
            return True
        if isinstance(msg, m.BoxMap):
            return self._take_map(msg)
        if isinstance(msg, m.Goal):
            if msg.cancel:  # the dispatcher's status says cancelled; keep the target we know
                return False
            self._goals.setdefault(msg.goal_id, GoalView()).goal = msg
            return True
        if isinstance(msg, m.GoalStatus):
            self._goals.setdefault(msg.goal_id, GoalView()).status = msg
            return True
        if isinstance(msg, m.Scan):
            first = msg.robot_id not in self._scans  # a snapshot shows only has_scan
            self._scans[msg.robot_id] = msg
            return first
        if isinstance(msg, m.CameraFrame):
            first = msg.robot_id not in self._cameras
            self._cameras[msg.robot_id] = msg
            return first
        return False

    def _take_map(self, bm: m.BoxMap) -> bool:
        if bm.stamp < self._map_stamp:
            return False
        self._map_stamp = bm.stamp
        boxes = {b.box_id: b for b in bm.boxes}
        for bid, old in self._boxes.items():
            new = boxes.get(bid)
            if (new is None and old.stamp > bm.stamp) or (new is not None and old.stamp > new.stamp):
                boxes[bid] = old
        self._boxes = boxes
        gone = set(bm.robots_gone) - set(bm.robots_alive)
        for rid, r in self._robots.items():
            r.gone = rid in gone
        return True

    # --- output ---------------------------------------------------------------------------

    @property
    def version(self) -> int:
        with self._lock:
            return self._version

    def _counts(self) -> tuple[int, int]:
        n_robots = sum(1 for r in self._robots.values() if r.pose is not None and not r.gone)
        return n_robots, len(self._boxes)

    def title(self) -> str:
        with self._lock:
            return title(self.fleet, *self._counts())

    def snapshot(self) -> dict:
        """Everything the page draws, JSON-able (see docs/view.md, WebSocket)."""
        with self._lock:
            n_robots, n_boxes = self._counts()
            robots = []
            for rid in sorted(self._robots):
                d = self._robots[rid].as_dict()
                d.update(has_scan=rid in self._scans, has_camera=rid in self._cameras)
                robots.append(d)
            boxes = [box_dict(self._boxes[b]) for b in sorted(self._boxes, key=lambda i: (len(i), i))]
            goals = [self._goals[g].as_dict(g) for g in sorted(self._goals)]
            states = Counter(b.state for b in self._boxes.values())
            return {
                "type": "snapshot", "fleet": self.fleet, "version": self._version,
                "title": title(self.fleet, n_robots, n_boxes), "sim_time_s": _r(self._sim_time, 3),
                "robots": robots, "boxes": boxes, "goals": goals,
                "counts": {"robots": n_robots, "boxes": n_boxes,
                           **{s: states.get(s, 0) for s in m.TRACK_STATES},
                           "goals": len(goals),
                           "delivered": sum(1 for g in goals if g["state"] == "delivered"),
                           "messages": sum(self._taken.values()),
                           "rejected": sum(self._rejected.values()),
                           "messages_by_schema": dict(sorted(self._taken.items())),
                           "rejected_by_kind": dict(sorted(self._rejected.items()))},
            }

    def scan_points(self, robot_id: str) -> dict | None:
        """The robot's latest scan placed in the map by its pose nearest the scan's stamp (the
        snapshot's frame): beams ``ranges`` (m) at ``angles`` (rad, laser frame), the laser's
        map pose, and ``points``, the map [x, y] of every hit (a range below ``range_max_m``
        and at least ``range_min_m``). None while there is no scan or no pose."""
        with self._lock:
            scan = self._scans.get(robot_id)
            poses = self._poses.get(robot_id)
            if scan is None or not poses:
                return None
            pose = min(poses, key=lambda p: abs(p.stamp - scan.stamp))
        return scan_in_map(scan, pose)

    def camera(self, robot_id: str) -> m.CameraFrame | None:
        """The robot's latest camera frame, or None."""
        with self._lock:
            return self._cameras.get(robot_id)


def scan_in_map(scan: m.Scan, pose: m.RobotPose) -> dict:
    """``scan`` placed in the map by the robot pose ``pose`` (see FleetState.scan_points)."""
    r = np.asarray(scan.ranges, dtype=float)
    a = scan.angles
    laser = compose(pose.pose.as_array(), scan.mount.as_array())
    hit = (r < scan.range_max_m) & (r >= scan.range_min_m)
    local = np.stack([r[hit] * np.cos(a[hit]), r[hit] * np.sin(a[hit])], axis=1)
    pts = transform_points(laser, local) if len(local) else np.zeros((0, 2))
    return {"type": "scan", "robot_id": scan.robot_id, "stamp": _r(scan.stamp, 3),
            "pose_stamp": _r(pose.stamp, 3), "frame_id": pose.frame_id,
            "laser_pose": [_r(v) for v in laser], "range_max_m": scan.range_max_m,
            "ranges": [_r(v, 3) for v in r], "angles": [_r(v, 5) for v in a],
            "points": [[_r(x, 3), _r(y, 3)] for x, y in pts]}
