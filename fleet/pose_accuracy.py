"""How well each robot knows where it is: its published poses against the world's truth.

Evaluation only (the truth key is for tests and reports, never for a robot). A robot's
``RobotPose`` at stamp ``t`` is compared with its true pose at ``t``, interpolated between the
two truth samples around ``t`` (heading on the shorter arc); a pose whose stamp the truth does
not cover yet waits (at most :data:`MAX_WAITING` per robot), one older than the truth kept is
dropped. Per robot: position RMSE and maximum (m), heading RMSE (rad), and the mean pose NEES
of ``(x, y, theta)`` against the pose's own covariance (3 when honest). Map frame, SI units.
With ``keep``, every scored pose is also kept in a :class:`~fleet.pose_track.PoseTrack` per
robot (``tracks``), for figures over time (``boxpush bench localise``).
"""

from __future__ import annotations

import bisect
import math
from collections import defaultdict, deque
from dataclasses import dataclass

import numpy as np

from protocol.frames import mahalanobis2, pose_error, wrap_angle

from .pose_track import PoseTrack

MAX_TRUTH = 3000  # truth samples kept per robot (60 s at 50 Hz)
MAX_WAITING = 200  # poses waiting for the truth to reach their stamp, per robot


@dataclass
class PoseStats:
    n: int = 0
    sq_pos: float = 0.0
    max_pos: float = 0.0
    sq_heading: float = 0.0
    nees: float = 0.0

    def as_dict(self) -> dict:
        if not self.n:
            return {"pose_samples": 0, "pose_rmse_m": None, "pose_max_m": None,
                    "heading_rmse_deg": None, "pose_mean_nees": None}
        return {"pose_samples": self.n,
                "pose_rmse_m": round(math.sqrt(self.sq_pos / self.n), 4),
                "pose_max_m": round(self.max_pos, 4),
                "heading_rmse_deg": round(math.degrees(math.sqrt(self.sq_heading / self.n)), 3),
                "pose_mean_nees": round(self.nees / self.n, 3)}


def interpolate(t0: float, p0, t1: float, p1, t: float) -> np.ndarray:
    """The pose at ``t`` between ``(t0, p0)`` and ``(t1, p1)`` (heading on the shorter arc)."""
    a = 0.0 if t1 <= t0 else (t - t0) / (t1 - t0)
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    out = p0 + a * (p1 - p0)
    out[2] = wrap_angle(p0[2] + a * wrap_angle(p1[2] - p0[2]))
    return out


class PoseAccuracy:
    def __init__(self, keep: bool = False) -> None:
        self._truth: dict[str, deque] = defaultdict(lambda: deque(maxlen=MAX_TRUTH))
        self._waiting: dict[str, deque] = defaultdict(lambda: deque(maxlen=MAX_WAITING))
        self.stats: dict[str, PoseStats] = defaultdict(PoseStats)
        self.tracks: dict[str, PoseTrack] | None = defaultdict(PoseTrack) if keep else None

    def add_truth(self, stamp: float, robot_id: str, pose) -> None:
        hist = self._truth[robot_id]
        if hist and stamp <= hist[-1][0]:
            if stamp < hist[-1][0] - 1.0:  # the world restarted: a new timeline
                hist.clear()
                self._waiting[robot_id].clear()
            else:
                return
        hist.append((stamp, np.asarray(pose, float)))
        self._score_waiting(robot_id)

    def add_estimate(self, stamp: float, robot_id: str, pose, covariance) -> None:
        self._waiting[robot_id].append((stamp, np.asarray(pose, float),
                                        np.asarray(covariance, float)))
        self._score_waiting(robot_id)

    def _score_waiting(self, robot_id: str) -> None:
        hist, waiting = self._truth[robot_id], self._waiting[robot_id]
        if not hist:
            return
        stamps = [s for s, _ in hist]
        keep = deque(maxlen=MAX_WAITING)
        for stamp, pose, P in waiting:
            if stamp > stamps[-1]:
                keep.append((stamp, pose, P))  # the truth has not reached it yet
                continue
            if stamp < stamps[0]:
                continue  # older than the truth kept
            k = bisect.bisect_left(stamps, stamp)
            if stamps[k] == stamp or k == 0:
                true = hist[k][1]
            else:
                true = interpolate(stamps[k - 1], hist[k - 1][1], stamps[k], hist[k][1], stamp)
            self._add(robot_id, stamp, pose, P, true)
        self._waiting[robot_id] = keep

    def _add(self, robot_id: str, stamp: float, pose, P, true) -> None:
        e = pose_error(pose, true)
        s = self.stats[robot_id]
        d = float(math.hypot(e[0], e[1]))
        nees = float(mahalanobis2(e, P))
        s.n += 1
        s.sq_pos += d * d
        s.max_pos = max(s.max_pos, d)
        s.sq_heading += float(e[2]) ** 2
        s.nees += nees
        if self.tracks is not None:
            self.tracks[robot_id].add(stamp, pose, true, nees)

    def report(self, robot_id: str) -> dict:
        return self.stats[robot_id].as_dict() if robot_id in self.stats else PoseStats().as_dict()
