"""Sensor scheduling and message building: which samples are due after a step, as protocol messages.

No zenoh here: the node publishes what :meth:`Sampler.sample` returns; the benchmark and the
tests call it directly.

Rates: each robot's encoders, laser and camera run at their spec's ``rate_hz``; a sample is taken
at the first physics step at or after its due time and stamped with that step's sim time (so at
100 Hz physics a 32 Hz laser has up to one step of jitter, and the mean rate is exact). Robot
``i`` of ``N`` (from 0) starts its laser and camera ``(i + 1) / N`` of a period late, which spreads the render
load over the steps. Sequence numbers count per robot and topic from 0, plus one counter each for
clock, truth and the tick. ``Sampler.clock(..., tick=True)`` is the Clock the caller publishes
to each robot after every step, after that robot's samples (the pacing handshake,
world_sim/pacing.py); the shared clock runs at ``clock_rate_hz``.

Randomness: each robot's encoders and laser draw from their own generator, spawned from the
scenario seed, so one robot's data does not depend on another's. Camera frame ``k`` of a robot
uses a generator seeded by ``(seed, robot index, k)``: a frame is the same whether or not earlier
frames were rendered (frames are rendered only while someone subscribes). The same scenario and
the same command sequence therefore give identical sensor data.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from protocol import messages as m
from protocol.frames import compose

from .scene import Scene
from .sensors.camera import intrinsics, render_camera
from .sensors.encoders import EncoderState, step_encoders
from .sensors.laser import simulate_scan
from .world import World

CAMERA_STREAM = 3


@dataclass
class Schedule:
    """A periodic due time in sim seconds."""

    period_s: float
    next_s: float
    count: int = 0

    def due(self, t: float, tol: float) -> bool:
        if t + tol < self.next_s:
            return False
        self.next_s += self.period_s
        if self.next_s <= t + tol:  # fell behind (should not happen): skip, do not burst
            self.next_s = t + self.period_s
        self.count += 1
        return True


@dataclass
class _RobotSensors:
    index: int
    encoders: Schedule
    laser: Schedule
    camera: Schedule
    enc_rng: np.random.Generator
    laser_rng: np.random.Generator
    enc_state: EncoderState = field(default_factory=EncoderState)
    last_wheels: tuple[float, float] = (0.0, 0.0)


@dataclass
class Samples:
    """The messages due after one step (any list may be empty)."""

    encoders: list[m.Encoders] = field(default_factory=list)
    scans: list[m.Scan] = field(default_factory=list)
    frames: list[m.CameraFrame] = field(default_factory=list)
    truth: m.Truth | None = None
    clock_due: bool = False
    cameras_skipped: int = 0


def _pose2d(p) -> m.Pose2D:
    return m.Pose2D.from_array(p)


class Sampler:
    """Owns the sensor state of every robot of one world (encoder counts, rngs, schedules)."""

    def __init__(self, world: World, source: str = "world") -> None:
        self.world = world
        self.source = source
        sc = world.scenario
        self.seed = sc.seed
        self._tol = world.step_s / 2
        n = len(sc.robots)
        streams = np.random.SeedSequence(sc.seed).spawn(2 * n)
        self._r: dict[str, _RobotSensors] = {}
        t0 = world.time
        for i, r in enumerate(sc.robots):
            lag = (i + 1) / n
            self._r[r.robot_id] = _RobotSensors(
                index=i,
                encoders=Schedule(1 / r.encoders.rate_hz, t0 + 1 / r.encoders.rate_hz),
                laser=Schedule(1 / r.laser.rate_hz, t0 + lag / r.laser.rate_hz),
                camera=Schedule(1 / r.camera.rate_hz, t0 + lag / r.camera.rate_hz),
                enc_rng=np.random.default_rng(streams[2 * i]),
                laser_rng=np.random.default_rng(streams[2 * i + 1]),
                last_wheels=world.wheel_angles(r.robot_id),
            )
        self._clock = Schedule(1 / sc.clock_rate_hz, t0 + 1 / sc.clock_rate_hz)
        self._truth = Schedule(1 / sc.truth_rate_hz, t0 + 1 / sc.truth_rate_hz)
        self._seq: dict[tuple[str, str], int] = {}

    def seq(self, robot_id: str, topic: str) -> int:
        k = (robot_id, topic)
        s = self._seq.get(k, 0)
        self._seq[k] = s + 1
        return s

    def sample(self, want_camera: Callable[[str], bool] = lambda rid: True) -> Samples:
        """The samples due at the world's current time; call once after each step."""
        w, t, out = self.world, self.world.time, Samples()
        scene: Scene | None = None
        for rid, rs in self._r.items():
            if rs.encoders.due(t, self._tol):
                out.encoders.append(self._encoders(rid, rs, t))
            laser_due = rs.laser.due(t, self._tol)
            camera_due = rs.camera.due(t, self._tol)
            if laser_due or camera_due:
                scene = scene or w.scene()
                base = scene.robots[rs.index].pose
            if laser_due:
                out.scans.append(self._scan(rid, rs, scene, base, t))
            if camera_due:
                if want_camera(rid):
                    out.frames.append(self._frame(rid, rs, scene, base, t))
                else:
                    out.cameras_skipped += 1
        if self._truth.due(t, self._tol):
            out.truth = self.truth(scene or w.scene())
        out.clock_due = self._clock.due(t, self._tol)
        return out

    def _encoders(self, rid: str, rs: _RobotSensors, t: float) -> m.Encoders:
        spec = self.world.robots[rid].cfg.encoders
        left, right = self.world.wheel_angles(rid)
        dl, dr = left - rs.last_wheels[0], right - rs.last_wheels[1]
        rs.last_wheels = (left, right)
        rs.enc_state = step_encoders(rs.enc_state, dl, dr, spec, rs.enc_rng)
        return m.Encoders(stamp=t, seq=self.seq(rid, "encoders"), source=self.source,
                          robot_id=rid, left_ticks=rs.enc_state.left_ticks,
                          right_ticks=rs.enc_state.right_ticks, ticks_per_rev=spec.ticks_per_rev,
                          wheel_radius_m=spec.wheel_radius_m,
                          wheel_separation_m=spec.wheel_separation_m)

    def _scan(self, rid: str, rs: _RobotSensors, scene: Scene, base, t: float) -> m.Scan:
        cfg = self.world.robots[rid].cfg
        spec = cfg.laser
        ranges = simulate_scan(compose(base, cfg.laser_mount), scene, spec, rs.laser_rng)
        return m.Scan(stamp=t, seq=self.seq(rid, "scan"), source=self.source, robot_id=rid,
                      frame_id=f"{rid}/laser", mount=_pose2d(cfg.laser_mount),
                      angle_min_rad=spec.angle_min_rad, angle_max_rad=spec.angle_max_rad,
                      angle_increment_rad=spec.angle_increment_rad, range_min_m=spec.range_min_m,
                      range_max_m=spec.range_max_m, ranges=ranges)

    def camera_rng(self, rs_index: int, frame_no: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, rs_index, CAMERA_STREAM, frame_no])

    def _frame(self, rid: str, rs: _RobotSensors, scene: Scene, base, t: float) -> m.CameraFrame:
        cfg = self.world.robots[rid].cfg
        spec = cfg.camera
        rng = self.camera_rng(rs.index, rs.camera.count)
        img = render_camera(compose(base, cfg.camera_mount), scene, spec, rng)
        fx, fy, cx, cy = intrinsics(spec)
        return m.CameraFrame(stamp=t, seq=self.seq(rid, "camera"), source=self.source,
                             robot_id=rid, frame_id=f"{rid}/camera",
                             mount=_pose2d(cfg.camera_mount), mount_height_m=spec.mount_height_m,
                             width=spec.width, height=spec.height, fx=fx, fy=fy, cx=cx, cy=cy,
                             image=img)

    def truth(self, scene: Scene | None = None) -> m.Truth:
        scene = scene or self.world.scene()
        robots = tuple(m.TruthRobot(robot_id=r.robot_id, pose=_pose2d(r.pose), radius_m=r.radius_m)
                       for r in scene.robots)
        boxes = tuple(m.TruthBox(box_id=b.box_id, pose=_pose2d(b.pose), length_m=b.length_m,
                                 width_m=b.width_m, faces=tuple(b.faces)) for b in scene.boxes)
        return m.Truth(stamp=scene.stamp, seq=self.seq("", "truth"), source=self.source,
                       robots=robots, boxes=boxes)

    def clock(self, realtime_factor: float, measured_factor: float, pace_lag_s: float = 0.0,
              paced: tuple[str, ...] = (), stalled: tuple[str, ...] = (),
              tick: bool = False) -> m.Clock:
        """The shared clock, or with ``tick`` the step's tick, the same for every robot (each
        robot's tick key carries one per step, so one sequence counts them all)."""
        return m.Clock(stamp=self.world.time, seq=self.seq("", "tick" if tick else "clock"),
                       source=self.source,
                       realtime_factor=realtime_factor,
                       measured_factor=max(0.0, measured_factor) if math.isfinite(
                           measured_factor) else 0.0, step_s=self.world.step_s,
                       pace_lag_s=pace_lag_s, paced=paced, stalled=stalled)
