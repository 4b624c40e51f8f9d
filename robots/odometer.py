"""The robot's dead reckoning from its encoder messages: the state (pose, wheel calibration
errors, laser offset) and its covariance (robots/calibration.py), twist, and the pose history
every sensor stamp is looked up in (robots/pose_history.py); corrections from the localisation
at a past stamp are applied there and the later steps run again.

Ticks are cumulative counts; the difference between two messages gives each wheel's distance
with the robot's own nominal wheel radius (or, without one, the radius the message states). A
jump of more than three times what the wheels can roll in that time (a counter reset, a corrupt
message) re-baselines instead of moving the robot. Frames and units as in robots/odometry.py.
Nothing here imports zenoh.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass

import numpy as np

from protocol import frames as F
from protocol import messages as m

from .calibration import CalibrationPrior, calibrated_step
from .odometry import OdometryParams, ticks_to_distances
from .pose_history import PoseHistory


@dataclass(frozen=True)
class Step:
    """One encoder interval: its end stamp, the wheel distances (None: re-baselined, no motion),
    the twist over it, and the state after it."""

    stamp: float
    ds: tuple[float, float] | None
    var: float  # each moving wheel's reading variance (tick quantisation), m^2
    twist: tuple[float, float]
    x: np.ndarray
    P: np.ndarray
    load_var: float = 0.0  # variance (m^2) of the slip along the heading over the step


class Odometer:
    """The robot's state ``x = [x, y, theta, e_l, e_r, e_s, b]`` and its covariance ``P``: the
    pose, the wheel calibration errors (robots/calibration.py) and the laser's range offset
    ``b`` (m), which odometry leaves alone and the localisation estimates (robots/localiser.py).

    Every step is kept for ``replay_s`` of sim time, so a correction at an earlier stamp (a
    scan handled after later encoder samples) is applied there and the steps after it run
    again (:meth:`correct`): the state is the same whatever order the messages were handled in.
    """

    N = 7

    def __init__(self, start_pose, start_sigma, params: OdometryParams,
                 calibration: CalibrationPrior, max_wheel_speed_m_s: float,
                 wheel_radius_m: float | None = None, counters: Counter | None = None,
                 offset_sigma_m: float = 0.0, replay_s: float = 1.0) -> None:
        self.start_pose = tuple(start_pose)
        self.start_sigma = tuple(start_sigma)
        self.params = params
        self.calibration = calibration
        self.max_wheel_speed_m_s = max_wheel_speed_m_s
        self.wheel_radius_m = wheel_radius_m
        self.offset_sigma_m = offset_sigma_m
        self.replay_s = replay_s
        self.counters = Counter() if counters is None else counters
        # Wheel slip under load (pushing a box: the wheels may turn while the body is held),
        # as a variance per metre the wheels roll, along the heading; set by the robot while
        # it pushes (0: the wheels' nominal slip only, robots/calibration.py).
        self.load_var_m2_per_m = 0.0
        self.history = PoseHistory()
        self.reset()

    def reset(self) -> None:
        """Back to the start pose, with no history (a world restart)."""
        self.x = np.zeros(self.N)
        self.x[:3] = self.start_pose
        self.x[2] = F.wrap_angle(self.x[2])
        self.P_full = np.zeros((self.N, self.N))
        self.P_full[:6, :6] = self.calibration.initial_covariance(
            np.diag(np.square(self.start_sigma)))
        self.P_full[6, 6] = self.offset_sigma_m**2
        self.twist = (0.0, 0.0)
        self._ticks: tuple[int, int] | None = None
        self._stamp = 0.0
        self._steps: deque[Step] = deque()
        self.history.clear()

    @property
    def pose(self) -> np.ndarray:
        return self.x[:3]

    @property
    def P(self) -> np.ndarray:
        """The pose covariance (3x3), calibration errors included."""
        return self.P_full[:3, :3]

    @property
    def stamp(self) -> float | None:
        """The newest encoder stamp taken (None before the first)."""
        return self._steps[-1].stamp if self._steps else None

    def update(self, msg: m.Encoders) -> None:
        prev, self._ticks = self._ticks, (msg.left_ticks, msg.right_ticks)
        ds = None
        var = 0.0
        if prev is not None:
            dl, dr = msg.left_ticks - prev[0], msg.right_ticks - prev[1]
            radius = self.wheel_radius_m or msg.wheel_radius_m
            ds_l, ds_r = ticks_to_distances(dl, dr, msg.ticks_per_rev, radius)
            dt = max(msg.stamp - self._stamp, 1e-3)
            limit = 3.0 * self.max_wheel_speed_m_s * dt + 0.01
            if abs(ds_l) > limit or abs(ds_r) > limit:
                self.counters["encoder_glitches"] += 1  # counter reset or corrupt: re-baseline
            else:
                ds = (ds_l, ds_r)
                q = 2.0 * math.pi * radius / msg.ticks_per_rev
                var = q * q / 12.0  # uniform over a tick
                d = self.params.wheel_separation_m
                self.twist = ((ds_l + ds_r) / 2 / dt, (ds_r - ds_l) / d / dt)
        self._stamp = msg.stamp
        load = 0.0 if ds is None else self.load_var_m2_per_m * 0.5 * (abs(ds[0]) + abs(ds[1]))
        self._advance(msg.stamp, ds, var, self.twist, load)
        while len(self._steps) > 2 and self._steps[1].stamp < msg.stamp - self.replay_s:
            self._steps.popleft()

    def _advance(self, stamp: float, ds, var: float, twist, load: float = 0.0) -> None:
        if ds is not None:
            pose, self.P_full = calibrated_step(self.x[:3], self.P_full, ds[0], ds[1],
                                                self.params, self.x[3:6], var)
            self.x = np.concatenate([pose, self.x[3:]])
            if load > 0.0:
                u = np.array([math.cos(self.x[2]), math.sin(self.x[2])])
                self.P_full[:2, :2] += load * np.outer(u, u)
        self._steps.append(Step(stamp, ds, var, twist, self.x.copy(), self.P_full.copy(),
                                load))
        self.history.add(stamp, self.x[:3], self.P_full[:3, :3], *twist)

    def at(self, stamp: float) -> tuple[np.ndarray, np.ndarray] | None:
        """The pose and covariance when a sample stamped ``stamp`` was taken, ``None`` if the
        history does not cover it."""
        return self.history.at(stamp)

    def state_at(self, stamp: float) -> tuple[float, np.ndarray, np.ndarray] | None:
        """``(stamp, x, P)`` at ``stamp``, ``None`` if the steps kept do not reach back to it
        or ``stamp`` is after the newest one. A stamp inside an encoder interval splits that
        step in two (the wheels taken at constant speed over it), so the state is the one at
        the stamp itself."""
        if not self._steps or stamp > self._steps[-1].stamp + 1e-9:
            return None
        if stamp < self._steps[0].stamp - 1e-9:
            return None
        k = len(self._steps) - 1
        while k > 0 and self._steps[k - 1].stamp > stamp - 1e-9:
            k -= 1
        s = self._steps[k]
        if abs(s.stamp - stamp) > 1e-9:
            if k == 0:
                return None
            self._split(k, stamp)
            s = self._steps[k]
        return s.stamp, s.x.copy(), s.P.copy()

    def _split(self, k: int, stamp: float) -> None:
        """Step ``k`` becomes two, the first ending at ``stamp``; the later steps run again."""
        before = self._steps[k - 1]
        later = [self._steps.pop() for _ in range(len(self._steps) - k)][::-1]
        whole = later[0]
        u = (stamp - before.stamp) / (whole.stamp - before.stamp)
        self.history.truncate_after(before.stamp)
        self.x, self.P_full = before.x.copy(), before.P.copy()
        ds = whole.ds
        half = None if ds is None else (u * ds[0], u * ds[1])
        rest = None if ds is None else ((1 - u) * ds[0], (1 - u) * ds[1])
        self._advance(stamp, half, 0.5 * whole.var, whole.twist, u * whole.load_var)
        self._advance(whole.stamp, rest, 0.5 * whole.var, whole.twist, (1 - u) * whole.load_var)
        for s in later[1:]:
            self._advance(s.stamp, s.ds, s.var, s.twist, s.load_var)

    def correct(self, stamp: float, x, P) -> None:
        """Replace the state after the step stamped ``stamp`` (one :meth:`state_at` returned) by
        ``(x, P)`` and run the steps after it again."""
        k = next((i for i in range(len(self._steps) - 1, -1, -1)
                  if abs(self._steps[i].stamp - stamp) <= 1e-9), None)
        if k is None:
            raise ValueError(f"odometer: no step stamped {stamp} to correct")
        later = [self._steps.pop() for _ in range(len(self._steps) - k - 1)][::-1]
        old = self._steps.pop()
        self.history.truncate_after(old.stamp)
        self.x = np.asarray(x, float).copy()
        self.x[2] = F.wrap_angle(self.x[2])
        self.P_full = np.asarray(P, float).copy()
        self._steps.append(Step(old.stamp, old.ds, old.var, old.twist, self.x.copy(),
                                self.P_full.copy(), old.load_var))
        self.history.add(old.stamp, self.x[:3], self.P_full[:3, :3], *old.twist)
        for s in later:
            self._advance(s.stamp, s.ds, s.var, s.twist, s.load_var)
