"""One robot's perception and control, driven by decoded messages (no zenoh here).

:class:`RobotCore` takes the world's sensor messages in (``on_encoders``, ``on_scan``,
``on_camera``) and returns the messages to publish (wheel commands, pose, box observations,
status). It runs odometry from the start pose, blob tracking on camera frames, the laser box fit
when the behaviour measures, and the transform of each fit into the map frame, with covariances
propagated all the way (protocol/frames.py).

Time is the simulation time carried by the messages: ``now`` is the newest stamp seen, and a
wheel command is stamped with it (the world applies it at that stamp plus its pace lag). Every
measurement uses the pose at its sensor's stamp, interpolated in the odometry history
(robots/pose_history.py): a scan's fit and a camera frame's bearings are composed with where the
robot was when they were taken, however late they are processed. A stamp that goes back by more
than ``restart_jump_s`` means the world restarted: the robot goes back to its start pose and
searches again. Samples whose sequence number does not advance are dropped as
duplicates or out of order. A camera or laser silent for ``sensor_timeout_s`` stops the robot and
shows in its status.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import Counter, deque

import numpy as np

from protocol import frames as F
from protocol import messages as m

from .behaviour import STOP, Behaviour, Command, State
from .calibration import calibrated_step
from .config import RobotConfig
from .blob import BlobDetector
from .box_model import BoxShape, ray_cast_box
from .laser_box import BoxFit, fit_box
from .localisation import (box_in_base, box_in_map, combine_fits, range_bias_covariance,
                           refer_fit)
from .odometry import ticks_to_distances
from .pose_history import PoseHistory
from .scan_outline import ScanView


class RobotCore:
    def __init__(self, config: RobotConfig, detector: BlobDetector) -> None:
        self.cfg = config
        self.box = config.boxes[0]
        self.detector = detector
        self.counters: Counter[str] = Counter()
        self._seq: Counter[str] = Counter()
        self._last_seq: dict[str, tuple[int, float]] = {}
        self._latency: deque[float] = deque(maxlen=200)
        self.behaviour = Behaviour(config.behaviour, np.random.default_rng(config.seed))
        self._reset_pose()
        self.now = 0.0
        self._last_seen = {"encoders": None, "scan": None, "camera": None}
        self._ticks: tuple[int, int] | None = None
        self.history = PoseHistory()
        self._points_base = np.zeros((0, 2))
        self._blobs: list = []
        self._fx = 0.0
        self._blob_theta: float | None = None
        self._fits: list[tuple[BoxFit, np.ndarray]] = []  # with the robot pose at the scan
        self._rejects = 0
        self._last_enc_stamp = 0.0
        self._target: tuple[str, float] | None = None  # colour and size (px) of the blob measured
        self._next = {"pose": 0.0, "cmd": 0.0, "status": 0.0}
        self._cmd = STOP
        self._v = (0.0, 0.0)
        self.faults: list[str] = []
        self.decode_errors = 0  # counted by the transport edge, reported in the status
        self.lag_s = 0.0  # sim time behind the world's newest clock, measured by the edge

    # --- helpers ------------------------------------------------------------------------

    def _reset_pose(self) -> None:
        self.pose = np.array(self.cfg.start_pose, dtype=float)
        self.pose[2] = F.wrap_angle(self.pose[2])
        self.P6 = self.cfg.calibration.initial_covariance(np.diag(np.square(self.cfg.start_sigma)))

    @property
    def P(self) -> np.ndarray:
        """The pose covariance (3x3), calibration errors included."""
        return self.P6[:3, :3]

    def _next_seq(self, topic: str) -> int:
        s = self._seq[topic]
        self._seq[topic] += 1
        return s

    def _fresh(self, topic: str, msg: m.Message) -> bool:
        """Drop duplicates and out-of-order samples; detect a world restart (time going back)."""
        if msg.robot_id != self.cfg.robot_id:
            self.counters["wrong_robot"] += 1
            return False
        if msg.stamp < self.now - self.cfg.restart_jump_s:
            self._restart(msg.stamp)
        last = self._last_seq.get(topic)
        if last is not None and (msg.seq <= last[0] or msg.stamp < last[1]):
            self.counters["dropped_stale"] += 1
            return False
        self._last_seq[topic] = (msg.seq, msg.stamp)
        if msg.stamp > self.now + 5.0 and self.now > 0.0:
            self.counters["time_jumps"] += 1
        self.now = max(self.now, msg.stamp)
        self._last_seen[topic] = msg.stamp
        return True

    def _restart(self, stamp: float) -> None:
        self.counters["world_restarts"] += 1
        self._reset_pose()
        self.now = stamp
        self._last_seq.clear()
        self._last_seen = dict.fromkeys(self._last_seen)  # the old timeline's stamps mean nothing
        self._ticks = None
        self.history.clear()
        self._fits.clear()
        self._next = {"pose": 0.0, "cmd": 0.0, "status": 0.0}
        self.behaviour = Behaviour(self.cfg.behaviour, self.behaviour.rng)
        self.behaviour.since = stamp

    def pose_at(self, stamp: float) -> tuple[np.ndarray, np.ndarray] | None:
        """The robot's pose and covariance when a sensor sample stamped ``stamp`` was taken
        (robots/pose_history.py), ``None`` if the odometry history does not cover it."""
        return self.history.at(stamp)

    # --- inputs -------------------------------------------------------------------------

    def on_encoders(self, msg: m.Encoders) -> list[m.Message]:
        if not self._fresh("encoders", msg):
            return []
        self.counters["encoders"] += 1
        t0 = time.perf_counter()
        prev, self._ticks = self._ticks, (msg.left_ticks, msg.right_ticks)
        if prev is not None:
            dl, dr = msg.left_ticks - prev[0], msg.right_ticks - prev[1]
            radius = self.cfg.wheel_radius_m or msg.wheel_radius_m
            ds_l, ds_r = ticks_to_distances(dl, dr, msg.ticks_per_rev, radius)
            dt = max(msg.stamp - self._last_enc_stamp, 1e-3)
            limit = 3.0 * self.cfg.max_wheel_speed_m_s * dt + 0.01
            if abs(ds_l) > limit or abs(ds_r) > limit:
                self.counters["encoder_glitches"] += 1  # counter reset or corrupt: re-baseline
            else:
                self.pose, self.P6 = calibrated_step(self.pose, self.P6, ds_l, ds_r,
                                                     self.cfg.odometry)
                d = self.cfg.odometry.wheel_separation_m
                self._v = ((ds_l + ds_r) / 2 / dt, (ds_r - ds_l) / d / dt)
        self._last_enc_stamp = msg.stamp
        self.history.add(msg.stamp, self.pose, self.P, *self._v)
        out = self._control()
        self._latency.append(time.perf_counter() - t0)
        return out

    def on_scan(self, msg: m.Scan) -> list[m.Message]:
        if not self._fresh("scan", msg):
            return []
        self.counters["scans"] += 1
        t0 = time.perf_counter()
        r = np.minimum(msg.ranges.astype(float), msg.range_max_m)
        a = msg.angles
        pts = np.column_stack([r * np.cos(a), r * np.sin(a)])
        self._points_base = F.transform_points(msg.mount.as_array(), pts)
        out = self._measure(msg) + self._control_without_encoders()
        self._latency.append(time.perf_counter() - t0)
        return out

    def on_camera(self, msg: m.CameraFrame) -> list[m.Message]:
        if not self._fresh("camera", msg):
            return []
        self.counters["frames"] += 1
        if self.behaviour.state not in (State.SEARCH, State.CENTRE):
            return self._control_without_encoders()
        at = self.pose_at(msg.stamp)
        if at is None:  # taken before the history (or too far ahead of it): no bearing in map
            self.counters["frames_without_pose"] += 1
            return self._control_without_encoders()
        t0 = time.perf_counter()
        blobs = self.detector.detect(msg.image, fx=msg.fx, cx=msg.cx)
        # Bearings in the base frame: camera mount heading plus the bearing in the camera.
        # Labels whose apparent size puts them beyond max_range_m are left for later.
        near = [b for b in blobs
                if b.size_px > 0 and msg.fx * self.box.label_diameter_m / b.size_px
                <= self.cfg.max_range_m * 1.2]
        self._blobs = [dataclasses.replace(b, bearing_rad=F.wrap_angle(b.bearing_rad
                                                                       + msg.mount.theta))
                       for b in near]
        self._blob_theta = float(at[0][2])  # the heading when the frame was taken
        self._fx = msg.fx
        self.counters["blobs"] += len(blobs)
        self._latency.append(time.perf_counter() - t0)
        return self._control_without_encoders()

    def check_sensors(self, now: float | None = None) -> list[str]:
        """Faults for sensors silent longer than ``sensor_timeout_s`` (sim time)."""
        now = self.now if now is None else now
        faults = []
        for topic in ("scan", "camera", "encoders"):
            seen = self._last_seen[topic]
            if seen is None or now - seen > self.cfg.sensor_timeout_s:
                faults.append(f"no {topic} for more than {self.cfg.sensor_timeout_s:g} s")
        return faults

    # --- control, measurement -----------------------------------------------------------

    def _control_without_encoders(self) -> list[m.Message]:
        """The control tick normally runs on encoder samples; when they stop but other sensors
        go on, run it here so the robot stops and its status says why."""
        seen = self._last_seen["encoders"]
        if self.now > self.cfg.sensor_timeout_s and (
                seen is None or self.now - seen > self.cfg.sensor_timeout_s):
            return self._control()
        return []

    def _control(self) -> list[m.Message]:
        now = self.now
        out: list[m.Message] = []
        faults = self.check_sensors(now) if now > self.cfg.sensor_timeout_s else []
        if faults and not self.faults:
            self.counters["sensor_losses"] += 1
        self.faults = faults
        if faults:
            self.behaviour.sensors_lost(now)
        else:
            self.behaviour.sensors_back(now)
        blob_theta, self._blob_theta = self._blob_theta, None
        cmd = self.behaviour.step(now, self.pose, self._blobs, blob_theta, self._points_base)
        if self.behaviour.state is State.MEASURE and self._target is None:
            self._target = (self.behaviour.target_colour, self._target_blob_size())
            self._fits.clear()
            self._rejects = 0
        if now >= self._next["cmd"] or cmd != self._cmd:
            self._next["cmd"] = now + self.cfg.cmd_period_s
            self._cmd = cmd
            out.append(self._wheel_command(cmd))
        if now >= self._next["pose"]:
            self._next["pose"] = now + self.cfg.pose_period_s
            out.append(self.pose_message())
        if now >= self._next["status"]:
            self._next["status"] = now + self.cfg.status_period_s
            out.append(self.status_message())
        return out

    def _target_blob_size(self) -> float:
        """Size (px) of the centred blob of the target colour, 0 if none is in view."""
        colour = self.behaviour.target_colour
        near = [b for b in self._blobs if b.colour == colour and abs(b.bearing_rad) < 0.1]
        return max((b.size_px for b in near), default=0.0)

    def _implausible(self, fit: BoxFit, scan: m.Scan) -> str:
        """Why a fit cannot be the box the camera centred on ('' if it can be)."""
        if fit.n_points < self.cfg.min_points:
            return "too few points"
        if fit.residual_m > self.cfg.max_residual_m:
            return "residual"
        if float(np.hypot(fit.pose[0], fit.pose[1])) > self.cfg.max_range_m:
            return "too far"
        # Free space: beams that the fitted box would stop but that read farther through it.
        pred, _ = ray_cast_box(fit.pose, scan.angles, BoxShape(self.box.length_m, self.box.width_m))
        margin = max(0.05, 5.0 * self.cfg.laser_sigma_m)
        through = np.isfinite(pred) & (scan.ranges > pred + margin)
        if int(through.sum()) > self.cfg.max_see_through:
            return "see-through"
        # The label's apparent size says roughly how far the face is.
        size_px = self._target[1] if self._target else 0.0
        if size_px > 0.0 and self._fx:
            r_cam = self._fx * self.box.label_diameter_m / size_px
            r_fit = float(np.hypot(fit.pose[0], fit.pose[1]))
            k = self.cfg.blob_range_ratio
            if not r_cam / k <= r_fit <= r_cam * k:
                return "blob range"
        return ""

    def _wheel_command(self, cmd: Command) -> m.WheelCommand:
        half = 0.5 * self.cfg.odometry.wheel_separation_m
        left = cmd.v_m_s - cmd.omega_rad_s * half
        right = cmd.v_m_s + cmd.omega_rad_s * half
        scale = max(1.0, abs(left) / self.cfg.max_wheel_speed_m_s,
                    abs(right) / self.cfg.max_wheel_speed_m_s)
        return m.WheelCommand(stamp=self.now, seq=self._next_seq("cmd"), source=self.cfg.robot_id,
                              robot_id=self.cfg.robot_id, left_m_s=left / scale,
                              right_m_s=right / scale)

    def _window(self, scan: m.Scan) -> tuple[float, float]:
        """Bearing window (laser frame) around the centred blob, sized by the range there."""
        b = F.wrap_angle(-scan.mount.theta)  # the blob is centred: straight ahead of the base
        i = int(np.clip(round((b - scan.angle_min_rad) / scan.angle_increment_rad), 0,
                        len(scan.ranges) - 1))
        r0 = float(np.median(scan.ranges[max(0, i - 2): i + 3]))
        half = math.atan2(0.5 * math.hypot(self.box.length_m, self.box.width_m) + 0.1,
                          max(r0, 0.3))
        return (b - half, b + half)

    def _measure(self, scan: m.Scan) -> list[m.Message]:
        beh = self.behaviour
        if beh.state is not State.MEASURE:
            self._target = None
            return []
        if beh.measure_timed_out(self.now):
            self.counters["measure_timeouts"] += 1
            beh.measured(self.now, None, ok=False)
            self._target = None
            return []
        # Settled when the scan was taken, not when it is handled (it may come late).
        if not beh.wants_measurement(scan.stamp) or self._target is None:
            return []
        at = self.pose_at(scan.stamp)
        if at is None:  # the odometry history does not reach the scan's stamp
            self.counters["scans_without_pose"] += 1
            return []
        colour = self._target[0]
        window = self._window(scan)
        fit = fit_box(ScanView.from_scan(scan, self.cfg.laser_sigma_m),
                      BoxShape(self.box.length_m, self.box.width_m, tuple(self.box.faces)),
                      window, colour or None)
        self.counters["fits"] += 1
        why = "no fit" if fit is None else self._implausible(fit, scan)
        if why:
            self.counters["rejected_fits"] += 1
            self.counters[f"rejected_{why.replace(' ', '_').replace('-', '_')}"] += 1
            self._rejects += 1
            if self._rejects >= 2:  # this face does not give a good fit from here: move on
                beh.measured(self.now, self._guess_xy(scan, window, at[0]), ok=False)
                self._target = None
            return []
        self._fits.append((fit, at[0]))
        if len(self._fits) < self.cfg.measure_scans:
            return []
        # Every fit in the laser frame of this scan's pose, the pose the robot had at its stamp.
        pose, P = at
        mount = scan.mount.as_array()
        fits = [refer_fit(f, p, pose, mount) for f, p in self._fits]
        rel_laser, P_laser, face = combine_fits(fits)
        P_laser = P_laser + range_bias_covariance(rel_laser, self.cfg.laser_bias_sigma_m)
        fit0 = fits[-1]
        self._fits = []
        rel, P_rel = box_in_base(mount, rel_laser, P_laser)
        glob, P_glob = box_in_map(pose, P, mount, rel_laser, P_laser)
        obs = m.BoxObservation(
            pose=m.PoseCov.from_arrays(glob, P_glob),
            relative=m.PoseCov.from_arrays(rel, P_rel),
            robot_pose=m.PoseCov.from_arrays(pose, P),
            face=face,
            n_faces=fit0.n_faces, n_points=int(fit0.n_points),
            residual_m=float(fit0.residual_m), method=fit0.method)
        beh.measured(self.now, (float(glob[0]), float(glob[1])), ok=True)
        self._target = None
        self.counters["observations"] += 1
        return [m.BoxObservations(stamp=scan.stamp, seq=self._next_seq("boxes"),
                                  source=self.cfg.robot_id, robot_id=self.cfg.robot_id,
                                  observations=[obs])]

    def _guess_xy(self, scan: m.Scan, window, pose) -> tuple[float, float] | None:
        b = 0.5 * (window[0] + window[1])
        i = int(np.clip(round((b - scan.angle_min_rad) / scan.angle_increment_rad), 0,
                        len(scan.ranges) - 1))
        r = float(scan.ranges[i])
        if r >= scan.range_max_m:
            return None
        p = F.transform_points(F.compose(pose, scan.mount.as_array()),
                               [[r * math.cos(b), r * math.sin(b)]])[0]
        return (float(p[0]), float(p[1]))

    # --- outputs ------------------------------------------------------------------------

    def pose_message(self) -> m.RobotPose:
        return m.RobotPose(stamp=self.now, seq=self._next_seq("pose"), source=self.cfg.robot_id,
                           robot_id=self.cfg.robot_id, pose=m.PoseCov.from_arrays(self.pose, self.P),
                           linear_m_s=float(self._v[0]), angular_rad_s=float(self._v[1]))

    def status_message(self, extra_faults: tuple[str, ...] = ()) -> m.RobotStatus:
        counters = dict(self.counters)
        counters["decode_errors"] = self.decode_errors
        lat = float(np.median(self._latency)) if self._latency else 0.0
        faults = tuple(self.faults) + tuple(extra_faults)
        return m.RobotStatus(stamp=self.now, seq=self._next_seq("status"),
                             source=self.cfg.robot_id, robot_id=self.cfg.robot_id,
                             state=self.behaviour.state.value, sensors_ok=not faults,
                             counters=counters, latency_s=lat, faults=faults,
                             lag_s=max(0.0, self.lag_s))
