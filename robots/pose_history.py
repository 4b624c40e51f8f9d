"""The robot's pose at any recent sensor stamp, from its odometry history.

Conventions (protocol/frames.py): poses ``[x, y, theta]`` of the base frame in ``map`` (m, rad),
``P`` their 3x3 covariance, stamps in sim seconds. Each entry is the odometry estimate right
after an encoder sample, with the body twist ``(v, omega)`` over the interval that ended there.

:meth:`PoseHistory.at` answers for a stamp:

* between two entries: interpolated (x, y linearly, theta along the shorter arc, ``P``
  linearly), which is what constant wheel speeds between encoder samples give;
* after the newest entry by at most ``max_extrapolation_s``: the newest pose moved on by its
  twist (the arc), the covariance grown by what an acceleration of up to ``accel_m_s2`` and
  ``alpha_rad_s2`` over the gap could add;
* before the oldest entry kept (``horizon_s``), or further ahead: ``None``; the caller refuses
  to measure rather than guess.

So a scan or a camera frame that arrives late, or out of order with the encoders, is composed
with the pose the robot had when it was taken. Nothing here imports zenoh.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from protocol.frames import symmetrize, wrap_angle


@dataclass(frozen=True)
class PoseSample:
    stamp: float
    pose: np.ndarray
    P: np.ndarray
    v_m_s: float = 0.0
    omega_rad_s: float = 0.0


def _arc(pose: np.ndarray, v: float, omega: float, dt: float) -> np.ndarray:
    """``pose`` moved by the twist ``(v, omega)`` for ``dt`` (exact for a constant twist)."""
    x, y, t = pose
    dth = omega * dt
    chord = v * dt * (math.sin(dth / 2) / (dth / 2) if abs(dth) > 1e-9 else 1.0)
    mid = t + dth / 2
    return np.array([x + chord * math.cos(mid), y + chord * math.sin(mid), wrap_angle(t + dth)])


def interpolate(a: PoseSample, b: PoseSample, stamp: float) -> tuple[np.ndarray, np.ndarray]:
    """The pose and covariance at ``stamp`` between samples ``a`` and ``b`` (a.stamp <= stamp
    <= b.stamp)."""
    span = b.stamp - a.stamp
    u = 0.0 if span <= 0 else min(1.0, max(0.0, (stamp - a.stamp) / span))
    xy = (1 - u) * a.pose[:2] + u * b.pose[:2]
    th = wrap_angle(a.pose[2] + u * wrap_angle(b.pose[2] - a.pose[2]))
    return np.array([xy[0], xy[1], th]), symmetrize((1 - u) * a.P + u * b.P)


def extrapolate(s: PoseSample, stamp: float, accel_m_s2: float,
                alpha_rad_s2: float) -> tuple[np.ndarray, np.ndarray]:
    """The pose and covariance at ``stamp`` after ``s``, at ``s``'s twist; first order."""
    dt = stamp - s.stamp
    pose = _arc(s.pose, s.v_m_s, s.omega_rad_s, dt)
    ds = s.v_m_s * dt
    th = s.pose[2] + s.omega_rad_s * dt / 2
    F = np.array([[1.0, 0.0, -ds * math.sin(th)], [0.0, 1.0, ds * math.cos(th)], [0.0, 0.0, 1.0]])
    d_pos = 0.5 * accel_m_s2 * dt * dt  # what an unseen change of speed moves the robot
    d_th = 0.5 * alpha_rad_s2 * dt * dt
    Q = np.diag([d_pos**2, d_pos**2, d_th**2])
    return pose, symmetrize(F @ s.P @ F.T + Q)


class PoseHistory:
    """Recent odometry poses, queried by stamp."""

    def __init__(self, horizon_s: float = 3.0, max_extrapolation_s: float = 0.05,
                 accel_m_s2: float = 1.0, alpha_rad_s2: float = 7.0) -> None:
        self.horizon_s = horizon_s
        self.max_extrapolation_s = max_extrapolation_s
        self.accel_m_s2 = accel_m_s2
        self.alpha_rad_s2 = alpha_rad_s2
        self._samples: deque[PoseSample] = deque()
        self._stamps: deque[float] = deque()

    def __len__(self) -> int:
        return len(self._samples)

    def clear(self) -> None:
        self._samples.clear()
        self._stamps.clear()

    def add(self, stamp: float, pose, P, v_m_s: float = 0.0, omega_rad_s: float = 0.0) -> None:
        """Append the estimate at ``stamp`` (stamps must not go back; an equal stamp replaces)."""
        if self._stamps and stamp < self._stamps[-1]:
            raise ValueError(f"pose history: stamp {stamp} before the newest {self._stamps[-1]}")
        if self._stamps and stamp == self._stamps[-1]:
            self._samples.pop()
            self._stamps.pop()
        self._samples.append(PoseSample(stamp, np.array(pose, float), np.array(P, float),
                                        float(v_m_s), float(omega_rad_s)))
        self._stamps.append(stamp)
        while len(self._stamps) > 2 and self._stamps[1] < stamp - self.horizon_s:
            self._samples.popleft()
            self._stamps.popleft()

    def truncate_after(self, stamp: float) -> None:
        """Drop the entries stamped after ``stamp`` (a correction rewrites them)."""
        while self._stamps and self._stamps[-1] > stamp:
            self._samples.pop()
            self._stamps.pop()

    def at(self, stamp: float) -> tuple[np.ndarray, np.ndarray] | None:
        """``(pose, P)`` at ``stamp``, or ``None`` if the history does not cover it."""
        if not self._samples:
            return None
        newest = self._samples[-1]
        if stamp >= newest.stamp:
            if stamp - newest.stamp > self.max_extrapolation_s:
                return None
            if stamp == newest.stamp:
                return newest.pose.copy(), newest.P.copy()
            return extrapolate(newest, stamp, self.accel_m_s2, self.alpha_rad_s2)
        if stamp < self._stamps[0]:
            return None
        i = bisect.bisect_right(self._stamps, stamp)  # stamps[i-1] <= stamp < stamps[i]
        return interpolate(self._samples[i - 1], self._samples[i], stamp)
