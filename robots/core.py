"""One robot's perception and control, driven by decoded messages (no zenoh here).

:class:`RobotCore` takes the world's sensor messages in (``on_encoders``, ``on_scan``,
``on_camera``) and returns the messages to publish (wheel commands, pose, box observations,
status). It wires parts that each do one thing, passed in (or built from the configuration):

- a :class:`~robots.gate.SampleGate`: which samples are taken (its own, fresh, in order), the
  newest stamp ``now``, a world restart (time going back), sensors gone silent;
- an :class:`~robots.odometer.Odometer`: dead reckoning with the calibration errors in the
  covariance, and the pose history every sensor stamp is looked up in;
- a :class:`~robots.localiser.Localiser`: each scan matched against the floor plan corrects
  the odometer at the scan's stamp; lost, the robot turns on the spot while it searches the plan;
- the blob detector (robots/blob.py), with the labels farther than the robot measures dropped;
- the :class:`~robots.behaviour.Behaviour`: search, centre, measure, move on;
- a :class:`~robots.measurer.BoxMeasurer`: the catalogue entry, the laser fits, their checks,
  the observation in the map frame;
- a :class:`~robots.tasking.TaskRunner`: the dispatcher's task (push a box to a goal), the
  pusher and the robot's own track of the pushed box; while a job runs it drives the robot
  instead of the behaviour, and its progress goes out on ``robots/<id>/task``. A look for a
  box the map lacks (robots/look.py) drives to its viewpoints and hands the wheels back to the
  behaviour at each, which searches afresh there (and measures what it finds) until the look
  moves on;
- an :class:`~robots.avoidance.Avoidance`: the other robots' published poses (``on_robot_pose``)
  and whether they push in contact (``on_robot_task``); ORCA slows and steers the command
  while the robot drives (exploring, going to a contact, re-positioning), never while it
  pushes in contact or waits docked (then the others give way);
- wheel kinematics (robots/kinematics.py) for the commands.

Time is the simulation time carried by the messages: a wheel command is stamped with ``now``
(the world applies it at that stamp plus its pace lag). Every measurement uses the pose at its
sensor's stamp, however late it is processed; a scan newer than the newest encoder sample
waits for the encoders to reach its stamp, so it is localised and measured at the same pose
whichever of the two came first. A camera or laser silent for
``sensor_timeout_s`` stops the robot and shows in its status.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import Counter, deque

import numpy as np

from protocol import frames as F
from protocol import messages as m

from .avoidance import Avoidance, Neighbour, OrcaParams
from .behaviour import STOP, Behaviour, Command, State, forward_clearance
from .blob import Blob, BlobDetector
from .config import RobotConfig
from .gate import Admit, SampleGate
from .floor_plan import FloorPlan
from .kinematics import wheel_speeds
from .localiser import Localiser, LocalisationState
from .look import Look, LookParams
from .measurer import BoxMeasurer, Measured, Refused, Target
from .odometer import Odometer
from .pusher import Pusher, PushParams
from .range_noise import RangeNoise
from .scan_match import ScanPoints
from .tasking import PUSH_SLIP_VAR_M2_PER_M, TaskRunner

LOOK_AROUND = Command(0.0, 0.4)  # what a lost robot does: turn slowly where it stands
COMMITTED_PHASES = ("push", "wait")  # a robot in contact with its box keeps its line
MEASURING = (State.CENTRE, State.MEASURE, State.REPORT)  # a look waits for these to end
DODGE_CLEAR_M = 0.3  # free corridor ahead (m) it needs to drive off out of a pusher's way


def near_labels(blobs: list[Blob], frame: m.CameraFrame, label_diameter_m: dict[str, float],
                max_range_m: float) -> list[Blob]:
    """The blobs whose apparent size puts them within ``max_range_m`` (a 20 % margin) of the
    camera, for a label of their colour ``label_diameter_m[colour]`` across (the largest the
    catalogue prints it), their bearings turned into the base frame."""
    return [dataclasses.replace(b, bearing_rad=F.wrap_angle(b.bearing_rad + frame.mount.theta))
            for b in blobs
            if b.size_px > 0 and frame.fx * label_diameter_m.get(b.colour, 0.0) / b.size_px
            <= max_range_m * 1.2]


class RobotCore:
    def __init__(self, config: RobotConfig, detector: BlobDetector, *,
                 gate: SampleGate | None = None, odometer: Odometer | None = None,
                 measurer: BoxMeasurer | None = None,
                 behaviour: Behaviour | None = None,
                 localiser: Localiser | None = None,
                 tasks: TaskRunner | None = None,
                 avoidance: Avoidance | None = None) -> None:
        c = self.cfg = config
        self.detector = detector
        self.counters: Counter[str] = Counter()
        self.gate = gate or SampleGate(c.robot_id, c.restart_jump_s, c.sensor_timeout_s,
                                       self.counters)
        self.odometer = odometer or Odometer(c.start_pose, c.start_sigma, c.odometry,
                                             c.calibration, c.max_wheel_speed_m_s,
                                             c.wheel_radius_m, self.counters,
                                             offset_sigma_m=c.measure.laser_bias_sigma_m)
        self.measurer = measurer or BoxMeasurer(c.boxes, c.measure, RangeNoise(c.laser_sigma_m))
        plan = FloorPlan.from_outlines(c.floor_plan) if c.floor_plan else None
        self.localiser = localiser or Localiser(plan, c.behaviour.robot_radius_m,
                                                counters=self.counters,
                                                noise=self.measurer.noise)
        self.behaviour = behaviour or Behaviour(c.behaviour, np.random.default_rng(c.seed))
        self.tasks = tasks or TaskRunner(
            c.robot_id, c.boxes, c.push_force_n,
            lambda: Pusher(PushParams(), c.behaviour.robot_radius_m, plan),
            lambda: self.measurer.noise.sigma_m, robot_radius_m=c.behaviour.robot_radius_m,
            make_look=lambda: Look(LookParams(), c.behaviour.robot_radius_m, plan))
        self._searches = 0  # the look's searches begun, as last seen (a new one: search afresh)
        self.avoidance = avoidance or Avoidance(OrcaParams(), c.behaviour.robot_radius_m,
                                                c.max_wheel_speed_m_s)
        self._label_m: dict[str, float] = {}  # per colour, the largest label it is printed on
        for k in c.boxes:
            for colour in k.label_colours:
                self._label_m[colour] = max(self._label_m.get(colour, 0.0), k.label_diameter_m)
        self._seq: Counter[str] = Counter()
        self._latency: deque[float] = deque(maxlen=200)
        # Wall seconds per scan localised, kept only where a benchmark puts a container here
        # (bench/localise_runs.py): a running robot keeps nothing per scan.
        self.localise_times_s: deque[float] | None = None
        self._pending_scan: m.Scan | None = None
        self._points_base = np.zeros((0, 2))
        self._blobs: list[Blob] = []
        self._fx = 0.0
        self._blob_theta: float | None = None
        self._rejects = 0
        self._next = {"pose": 0.0, "cmd": 0.0, "status": 0.0, "task": 0.0}
        self._phase = ""
        self._cmd = STOP
        self.faults: list[str] = []
        self.decode_errors = 0  # counted by the transport edge, reported in the status
        self.lag_s = 0.0  # sim time behind the world's newest clock, measured by the edge

    # --- what the parts know ------------------------------------------------------------

    @property
    def now(self) -> float:
        return self.gate.now

    @property
    def pose(self) -> np.ndarray:
        return self.odometer.pose

    @property
    def P(self) -> np.ndarray:
        """The pose covariance (3x3), calibration errors included."""
        return self.odometer.P

    def pose_at(self, stamp: float) -> tuple[np.ndarray, np.ndarray] | None:
        """The robot's pose and covariance when a sensor sample stamped ``stamp`` was taken,
        ``None`` if the odometry history does not cover it."""
        return self.odometer.at(stamp)

    def check_sensors(self, now: float | None = None) -> list[str]:
        """Faults for sensors silent longer than ``sensor_timeout_s`` (sim time)."""
        return self.gate.faults(now)

    def _next_seq(self, topic: str) -> int:
        s = self._seq[topic]
        self._seq[topic] += 1
        return s

    def _take(self, topic: str, msg: m.Message) -> bool:
        verdict = self.gate.admit(topic, msg)
        if verdict is Admit.RESTART:
            self._reset(msg.stamp)
        return verdict is not Admit.DROP

    def world_restarted(self, stamp: float) -> None:
        """The world restarted (its clock from 0; told by the edge, robots/timeline.py): forget
        its old timeline and start again from the start pose; ``stamp`` is the new world's first
        sample's."""
        self.gate.restart(stamp)
        self._reset(stamp)

    def _reset(self, stamp: float) -> None:
        """Back to the start pose with nothing of the old world: no odometry interval across
        the restart, no pose history, no pending scan, measurement, task or schedule."""
        self.odometer.reset()
        self.localiser.reset()
        self.measurer.reset()
        self._pending_scan = None
        self._blobs, self._blob_theta = [], None  # the old world's camera frame and scan
        self._points_base = np.zeros((0, 2))
        self._next = {"pose": 0.0, "cmd": 0.0, "status": 0.0, "task": 0.0}
        self.tasks.stand_down()
        self.avoidance.reset()  # the old world's neighbours
        self.behaviour = Behaviour(self.cfg.behaviour, self.behaviour.rng)
        self.behaviour.since = stamp

    # --- inputs -------------------------------------------------------------------------

    def on_encoders(self, msg: m.Encoders) -> list[m.Message]:
        if not self._take("encoders", msg):
            return []
        self.counters["encoders"] += 1
        t0 = time.perf_counter()
        self.odometer.update(msg)
        out = []
        pending = self._pending_scan
        if pending is not None and self._scan_due(pending):
            self._pending_scan = None
            out += self._handle_scan(pending)
        out += self._control()
        self._latency.append(time.perf_counter() - t0)
        return out

    def on_scan(self, msg: m.Scan) -> list[m.Message]:
        if not self._take("scan", msg):
            return []
        self.counters["scans"] += 1
        if not self._scan_due(msg):  # the encoders have not reached its stamp yet
            if self._pending_scan is not None:
                self.counters["scans_overtaken"] += 1
            self._pending_scan = msg
            return self._control_without_encoders()
        t0 = time.perf_counter()
        out = self._handle_scan(msg) + self._control_without_encoders()
        self._latency.append(time.perf_counter() - t0)
        return out

    def _scan_due(self, msg: m.Scan) -> bool:
        newest = self.odometer.stamp
        return newest is not None and msg.stamp <= newest + 1e-9

    def _off_pushed_box(self, pts: ScanPoints, stamp: float) -> ScanPoints:
        """The beams without those on the box this robot pushes (where its own track puts it):
        the box is not in the floor plan, and docked to it a robot sees little else, so
        counted among the scan's returns it left too few on the walls for any fix (the pose
        then ran on odometry alone for the whole push); the side walls still seen fix the
        pose across the push direction and the heading."""
        at = self.pose_at(stamp)
        if at is None or len(pts) == 0:
            return pts
        off = self.tasks.off_pushed_box(pts.in_map(at[0], float(self.odometer.x[6]))[0])
        return pts if off is None else pts.keep(off)

    def _offset_corrected(self, msg: m.Scan) -> m.Scan:
        """The scan with the range offset the localisation estimated taken off its returns; the
        measurer is told how well the offset is known now."""
        b = float(self.odometer.x[6])
        self.measurer.offset_sigma_m = math.sqrt(max(self.odometer.P_full[6, 6], 0.0))
        if b == 0.0:
            return msg
        r = msg.ranges.astype(float)
        hit = r < msg.range_max_m - 1e-6
        r[hit] = np.clip(r[hit] - b, msg.range_min_m, msg.range_max_m)
        return dataclasses.replace(msg, ranges=r.astype(msg.ranges.dtype))

    def _handle_scan(self, msg: m.Scan) -> list[m.Message]:
        t0 = time.perf_counter()
        if self.localiser.plan is not None:
            pts = ScanPoints.from_scan(msg.ranges, msg.angles, msg.mount.as_array(),
                                       msg.range_max_m)
            pts = self._off_pushed_box(pts, msg.stamp)
            self.localiser.update(self.odometer, pts, msg.stamp, self.measurer.noise.sigma_m)
            if self.localise_times_s is not None:
                self.localise_times_s.append(time.perf_counter() - t0)
            msg = self._offset_corrected(msg)
        r = np.minimum(msg.ranges.astype(float), msg.range_max_m)
        a = msg.angles
        pts = np.column_stack([r * np.cos(a), r * np.sin(a)])
        self._points_base = F.transform_points(msg.mount.as_array(), pts)
        if self.tasks.tracking:
            return self._track_pushed(msg)
        return self._measure(msg)

    def on_task(self, msg: m.Task) -> list[m.Message]:
        """The dispatcher's task for this robot (another robot's is counted and ignored)."""
        if msg.robot_id != self.cfg.robot_id:
            self.counters["tasks_not_mine"] += 1
            return []
        self.counters["tasks"] += 1
        self.tasks.on_task(msg, self.now)
        if not self.tasks.active:
            self.behaviour.sensors_back(self.now)
        self._next["task"] = 0.0  # say at once what it does about it
        return []

    def on_robot_pose(self, msg: m.RobotPose) -> list[m.Message]:
        """Another robot's published pose (this robot's own is ignored): a neighbour to avoid."""
        if msg.robot_id == self.cfg.robot_id or msg.frame_id != "map":
            return []
        self.counters["neighbour_poses"] += 1
        P = msg.pose.covariance
        self.avoidance.neighbour(msg.robot_id, Neighbour(
            msg.stamp, (msg.pose.x, msg.pose.y, msg.pose.theta),
            ((float(P[0][0]), float(P[0][1])), (float(P[1][0]), float(P[1][1]))),
            msg.linear_m_s, msg.angular_rad_s))
        return []

    def on_robot_task(self, msg: m.TaskProgress) -> list[m.Message]:
        """Another robot's task progress: pushing in contact or waiting docked, it does not
        give way, and this robot takes all of the avoiding."""
        if msg.robot_id != self.cfg.robot_id:
            self.avoidance.committed(msg.robot_id, msg.stamp, msg.phase in COMMITTED_PHASES)
        return []

    def on_map_box(self, msg: m.FusedBox) -> list[m.Message]:
        """A box of the shared map: an obstacle for the pushed box's path, or the pushed box."""
        self.tasks.on_map_box(msg)
        return []

    def _track_pushed(self, scan: m.Scan) -> list[m.Message]:
        """The pushed box fitted in this scan, published for the map."""
        if not self.localiser.confident:
            return []
        at = self.pose_at(scan.stamp)
        if at is None:
            return []
        obs = self.tasks.on_scan(scan, at, robots=self.avoidance.positions(scan.stamp))
        if obs is None:
            self.counters["pushed_box_unfitted"] += 1
            return []
        self.counters["pushed_box_fits"] += 1
        return [m.BoxObservations(stamp=scan.stamp, seq=self._next_seq("boxes"),
                                  source=self.cfg.robot_id, robot_id=self.cfg.robot_id,
                                  observations=[obs])]

    def on_camera(self, msg: m.CameraFrame) -> list[m.Message]:
        if not self._take("camera", msg):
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
        # Labels whose apparent size puts them beyond max_range_m are left for later.
        self._blobs = near_labels(blobs, msg, self._label_m, self.cfg.measure.max_range_m)
        self._blob_theta = float(at[0][2])  # the heading when the frame was taken
        self._fx = msg.fx
        self.counters["blobs"] += len(blobs)
        self._latency.append(time.perf_counter() - t0)
        return self._control_without_encoders()

    # --- control, measurement -----------------------------------------------------------

    def _control_without_encoders(self) -> list[m.Message]:
        """The control tick normally runs on encoder samples; when they stop but other sensors
        go on, run it here so the robot stops and its status says why."""
        if self.now > self.cfg.sensor_timeout_s and self.gate.silent("encoders"):
            return self._control()
        return []

    def _control(self) -> list[m.Message]:
        now = self.now
        out: list[m.Message] = []
        faults = self.check_sensors(now) if now > self.cfg.sensor_timeout_s else []
        if faults and not self.faults:
            self.counters["sensor_losses"] += 1
        self.faults = faults
        if faults or self.localiser.holding:  # blind, lost or unsure: no task
            self.behaviour.sensors_lost(now)
        else:
            self.behaviour.sensors_back(now)
        blob_theta, self._blob_theta = self._blob_theta, None
        # Pushing, the wheels may slip against the load (counted by the encoders, not moved):
        # the pose covariance says so, so the walls seen again afterwards correct it rather
        # than look inconsistent (lost).
        self.odometer.load_var_m2_per_m = (PUSH_SLIP_VAR_M2_PER_M if self.tasks.phase == "push"
                                           else 0.0)
        job = None
        if self.tasks.task is not None and not faults and not self.localiser.holding:
            job = self.tasks.step(now, self.pose, self._points_base,
                                  measuring=self.behaviour.state in MEASURING)
            n = self.tasks.searches
            if n > self._searches:  # a look's next viewpoint: search afresh from here
                look = self.tasks.look
                self.behaviour.search_here(now, tuple(look.place), look.params.ring_m)
            self._searches = n
        if job is not None:
            cmd = job
        else:
            cmd = self.behaviour.step(now, self.pose, self._blobs, blob_theta,
                                      self._points_base)
        if faults:
            cmd = STOP if self.tasks.task is not None else cmd
        elif self.localiser.holding:
            cmd = LOOK_AROUND  # turn on the spot: other headings show other walls
        elif self.tasks.phase not in COMMITTED_PHASES:
            cmd = self._avoid(now, cmd)
        if self.behaviour.state is State.MEASURE and self.measurer.target is None:
            self.measurer.begin(Target(self.behaviour.target_colour, self._target_blob_size(),
                                       self._fx))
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
        if now >= self._next["task"] or self.tasks.phase != self._phase:
            self._next["task"] = now + self.cfg.task_period_s
            self._phase = self.tasks.phase
            out.append(self.progress_message())
        return out

    def _avoid(self, now: float, cmd: Command) -> Command:
        """``cmd`` slowed and steered by ORCA round the other robots. The scan's stop, applied
        before, still holds: avoidance speeds up only to get out of the way, and only with
        ``DODGE_CLEAR_M`` free ahead in the scan."""
        r = self.cfg.behaviour.robot_radius_m
        clear = forward_clearance(self._points_base, r + 0.03) - r >= DODGE_CLEAR_M
        v, w = self.avoidance.command(now, self.pose, self.P[:2, :2], self.odometer.twist[0],
                                      cmd.v_m_s, cmd.omega_rad_s, clear_ahead=clear)
        if (v, w) == (cmd.v_m_s, cmd.omega_rad_s):
            return cmd
        self.counters["avoided"] += 1
        return Command(v, w)

    def _target_blob_size(self) -> float:
        """Size (px) of the centred blob of the target colour, 0 if none is in view."""
        colour = self.behaviour.target_colour
        near = [b for b in self._blobs if b.colour == colour and abs(b.bearing_rad) < 0.1]
        return max((b.size_px for b in near), default=0.0)

    def _wheel_command(self, cmd: Command) -> m.WheelCommand:
        left, right = wheel_speeds(cmd.v_m_s, cmd.omega_rad_s,
                                   self.cfg.odometry.wheel_separation_m,
                                   self.cfg.max_wheel_speed_m_s)
        return m.WheelCommand(stamp=self.now, seq=self._next_seq("cmd"), source=self.cfg.robot_id,
                              robot_id=self.cfg.robot_id, left_m_s=left, right_m_s=right)

    def _measure(self, scan: m.Scan) -> list[m.Message]:
        beh, meas = self.behaviour, self.measurer
        if beh.state is not State.MEASURE:
            meas.reset()
            return []
        if not self.localiser.confident:  # no observation from a pose being confirmed
            self.counters["scans_unsure_pose"] += 1
            return []
        if beh.measure_timed_out(self.now):
            self.counters["measure_timeouts"] += 1
            beh.measured(self.now, None, ok=False)
            meas.reset()
            return []
        # Settled when the scan was taken, not when it is handled (it may come late).
        if not beh.wants_measurement(scan.stamp) or meas.target is None:
            return []
        at = self.pose_at(scan.stamp)
        if at is None:  # the odometry history does not reach the scan's stamp
            self.counters["scans_without_pose"] += 1
            return []
        outcome = meas.add(scan, at, self._shared_pose_covariance(scan.stamp, at[1]))
        self.counters["fits"] += 1
        if isinstance(outcome, Refused):
            self.counters["rejected_fits"] += 1
            self.counters[f"rejected_{outcome.reason.replace(' ', '_').replace('-', '_')}"] += 1
            self._rejects += 1
            if self._rejects >= 2:  # this face does not give a good fit from here: move on
                beh.measured(self.now, meas.guess_xy(scan, at[0]), ok=False)
                meas.reset()
            return []
        if not isinstance(outcome, Measured):
            return []
        beh.measured(self.now, outcome.box_xy, ok=True)
        self.counters["observations"] += 1
        return [m.BoxObservations(stamp=scan.stamp, seq=self._next_seq("boxes"),
                                  source=self.cfg.robot_id, robot_id=self.cfg.robot_id,
                                  observations=[outcome.observation])]

    def _shared_pose_covariance(self, stamp: float, P_pose: np.ndarray) -> np.ndarray | None:
        """The part of the pose covariance at ``stamp`` that the robot's poses at other stamps
        share: what its constant unknowns (wheel errors, laser offset) explain,
        ``P_pe P_ee^+ P_ep``; the rest is the scans' and the slip's, fresh at each fix. None
        without a floor plan: a dead-reckoned pose's error is one slow drift, all of it shared."""
        if self.localiser.plan is None:
            return None
        at = self.odometer.state_at(stamp)
        if at is None or self.localiser.state is not LocalisationState.TRACKING:
            return P_pose
        P = at[2]
        S = P[:3, 3:] @ np.linalg.pinv(P[3:, 3:]) @ P[3:, :3]
        vals, vecs = np.linalg.eigh(F.symmetrize(P_pose - S))  # never more than the whole
        return F.symmetrize(P_pose - (vecs * np.clip(vals, 0.0, None)) @ vecs.T)

    # --- outputs ------------------------------------------------------------------------

    @property
    def localisation(self) -> LocalisationState:
        return self.localiser.state

    def pose_message(self) -> m.RobotPose:
        v, w = self.odometer.twist
        return m.RobotPose(stamp=self.now, seq=self._next_seq("pose"), source=self.cfg.robot_id,
                           robot_id=self.cfg.robot_id, pose=m.PoseCov.from_arrays(self.pose, self.P),
                           linear_m_s=float(v), angular_rad_s=float(w),
                           localisation=self.localiser.state.value)

    def progress_message(self) -> m.TaskProgress:
        ready = not self.faults and (self.localiser.plan is None or self.localiser.confident)
        return self.tasks.progress(self.now, self._next_seq("task"), ready)

    def status_message(self, extra_faults: tuple[str, ...] = ()) -> m.RobotStatus:
        counters = dict(self.counters)
        counters["decode_errors"] = self.decode_errors
        lat = float(np.median(self._latency)) if self._latency else 0.0
        faults = tuple(self.faults) + tuple(extra_faults)
        return m.RobotStatus(stamp=self.now, seq=self._next_seq("status"),
                             source=self.cfg.robot_id, robot_id=self.cfg.robot_id,
                             state=(self.tasks.phase if self.tasks.task is not None
                                    else self.behaviour.state.value), sensors_ok=not faults,
                             counters=counters, latency_s=lat, faults=faults,
                             lag_s=max(0.0, self.lag_s),
                             laser_sigma_m=self.measurer.noise.sigma_m)
