"""The robot's dead reckoning from its encoder messages: pose, 6x6 covariance with the wheel
calibration errors (robots/calibration.py), twist, and the pose history every sensor stamp is
looked up in (robots/pose_history.py).

Ticks are cumulative counts; the difference between two messages gives each wheel's distance
with the robot's own nominal wheel radius (or, without one, the radius the message states). A
jump of more than three times what the wheels can roll in that time (a counter reset, a corrupt
message) re-baselines instead of moving the robot. Frames and units as in robots/odometry.py.
Nothing here imports zenoh.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from protocol import frames as F
from protocol import messages as m

from .calibration import CalibrationPrior, calibrated_step
from .odometry import OdometryParams, ticks_to_distances
from .pose_history import PoseHistory


class Odometer:
    def __init__(self, start_pose, start_sigma, params: OdometryParams,
                 calibration: CalibrationPrior, max_wheel_speed_m_s: float,
                 wheel_radius_m: float | None = None, counters: Counter | None = None) -> None:
        self.start_pose = tuple(start_pose)
        self.start_sigma = tuple(start_sigma)
        self.params = params
        self.calibration = calibration
        self.max_wheel_speed_m_s = max_wheel_speed_m_s
        self.wheel_radius_m = wheel_radius_m
        self.counters = Counter() if counters is None else counters
        self.history = PoseHistory()
        self.reset()

    def reset(self) -> None:
        """Back to the start pose, with no history (a world restart)."""
        self.pose = np.array(self.start_pose, dtype=float)
        self.pose[2] = F.wrap_angle(self.pose[2])
        self.P6 = self.calibration.initial_covariance(np.diag(np.square(self.start_sigma)))
        self.twist = (0.0, 0.0)
        self._ticks: tuple[int, int] | None = None
        self._stamp = 0.0
        self.history.clear()

    @property
    def P(self) -> np.ndarray:
        """The pose covariance (3x3), calibration errors included."""
        return self.P6[:3, :3]

    def update(self, msg: m.Encoders) -> None:
        prev, self._ticks = self._ticks, (msg.left_ticks, msg.right_ticks)
        if prev is not None:
            dl, dr = msg.left_ticks - prev[0], msg.right_ticks - prev[1]
            radius = self.wheel_radius_m or msg.wheel_radius_m
            ds_l, ds_r = ticks_to_distances(dl, dr, msg.ticks_per_rev, radius)
            dt = max(msg.stamp - self._stamp, 1e-3)
            limit = 3.0 * self.max_wheel_speed_m_s * dt + 0.01
            if abs(ds_l) > limit or abs(ds_r) > limit:
                self.counters["encoder_glitches"] += 1  # counter reset or corrupt: re-baseline
            else:
                self.pose, self.P6 = calibrated_step(self.pose, self.P6, ds_l, ds_r, self.params)
                d = self.params.wheel_separation_m
                self.twist = ((ds_l + ds_r) / 2 / dt, (ds_r - ds_l) / d / dt)
        self._stamp = msg.stamp
        self.history.add(msg.stamp, self.pose, self.P, *self.twist)

    def at(self, stamp: float) -> tuple[np.ndarray, np.ndarray] | None:
        """The pose and covariance when a sample stamped ``stamp`` was taken, ``None`` if the
        history does not cover it."""
        return self.history.at(stamp)
