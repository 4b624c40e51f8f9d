"""Router, world and one robot as real processes; the test subscribes like any user would."""

from __future__ import annotations

import math
import os
import signal
import threading
import time

import numpy as np
import pytest
import zenoh

from protocol import keys
from protocol import messages as m
from protocol.frames import mahalanobis2, pose_error
from protocol.session import ErrorCounter, make_config, open_session, subscribe
from protocol.stats import quantile
from support import robot_config_files
from world_sim.scenario import DEFAULT_SCENARIO

pytestmark = pytest.mark.integration
# An observation's covariance is now nearly all its fit's (the pose is known to a millimetre), and
# one-face fits run a little overconfident (the closed loop's mean observation NEES is 3.5-3.9):
# the 99.99 % quantile, with the error bound at 5 cm where dead reckoning needed 10.
GATE = quantile(0.9999, 3)


def _rect_gap(px, py, b: m.TruthBox):
    c, s = math.cos(b.pose.theta), math.sin(b.pose.theta)
    lx = c * (px - b.pose.x) + s * (py - b.pose.y)
    ly = -s * (px - b.pose.x) + c * (py - b.pose.y)
    return math.hypot(max(abs(lx) - b.length_m / 2, 0), max(abs(ly) - b.width_m / 2, 0))


class Recorder:
    def __init__(self, session, fleet="default"):
        self.lock = threading.Lock()
        self.truth: m.Truth | None = None
        self.checks: list[tuple[float, float]] = []  # (nees, error m)
        self.min_gap = math.inf
        self.status: m.RobotStatus | None = None
        self.poses = 0
        self.alive: set[str] = set()
        self.errors = ErrorCounter(__import__("logging").getLogger("test"))
        self.subs = [
            subscribe(session, keys.truth(fleet), m.Truth, self.on_truth, self.errors),
            subscribe(session, keys.boxes(fleet, "r1"), m.BoxObservations, self.on_boxes,
                      self.errors),
            subscribe(session, keys.status(fleet, "r1"), m.RobotStatus, self.on_status,
                      self.errors),
            subscribe(session, keys.pose(fleet, "r1"), m.RobotPose, self.on_pose, self.errors),
            session.liveliness().declare_subscriber(keys.all_alive(fleet, "robot"), self.on_alive,
                                                    history=True),
        ]

    def on_truth(self, t: m.Truth, _k):
        with self.lock:
            self.truth = t
            r = next(r for r in t.robots if r.robot_id == "r1")
            gap = min(_rect_gap(r.pose.x, r.pose.y, b) for b in t.boxes) - r.radius_m
            self.min_gap = min(self.min_gap, gap)

    def on_boxes(self, msg: m.BoxObservations, _k):
        with self.lock:
            for o in msg.observations:
                tb = min(self.truth.boxes, key=lambda b: math.hypot(b.pose.x - o.pose.x,
                                                                    b.pose.y - o.pose.y))
                e = pose_error(o.pose.as_array(), tb.pose.as_array())
                self.checks.append((mahalanobis2(e, o.pose.covariance), math.hypot(e[0], e[1])))

    def on_status(self, msg, _k):
        with self.lock:
            self.status = msg

    def on_pose(self, msg, _k):
        with self.lock:
            self.poses += 1

    def on_alive(self, sample):
        ident = keys.parse(str(sample.key_expr)).ident
        with self.lock:
            (self.alive.add if sample.kind == zenoh.SampleKind.PUT else self.alive.discard)(ident)


def test_robot_observes_boxes_that_match_the_truth(procs, router, tmp_path):
    common = ["--connect", router]
    (config,) = robot_config_files(tmp_path, DEFAULT_SCENARIO, "r1")
    procs.boxpush("world", "world", "--scenario", str(DEFAULT_SCENARIO), "--realtime-factor", "3",
                  *common)
    robot = procs.boxpush("robot", "robot", config, *common)
    with open_session(make_config(connect=[router], env={})) as session:
        rec = Recorder(session)
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            with rec.lock:
                if len(rec.checks) >= 3 and rec.status is not None:
                    break
            assert robot.poll() is None, procs.log("robot")
            time.sleep(0.2)
        with rec.lock:
            checks, status, gap, poses = list(rec.checks), rec.status, rec.min_gap, rec.poses
            alive = set(rec.alive)
        assert len(checks) >= 3, procs.log("robot")[-3000:]
        for nees, err in checks:
            assert nees < GATE and err < 0.05, checks
        assert gap > 0.02, f"robot came within {gap:.3f} m of a box"
        assert poses > 20 and status.sensors_ok and status.counters["observations"] >= 1
        assert status.counters["decode_errors"] == 0
        assert "r1" in alive
        assert rec.errors.total == 0

        os.kill(robot.pid, signal.SIGTERM)
        assert robot.wait(5) == 0, procs.log("robot")
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and "r1" in rec.alive:
            time.sleep(0.05)
        assert "r1" not in rec.alive, "the robot's liveliness token outlived it"


def test_bad_payloads_on_robot_sensor_keys_are_counted_not_fatal(procs, router):
    robot = procs.boxpush("robot", "robot", "--id", "r1", "--start", "1,1,0", "--connect", router)
    with open_session(make_config(connect=[router], env={})) as session:
        status: list[m.RobotStatus] = []
        sub = subscribe(session, keys.status("default", "r1"), m.RobotStatus,
                        lambda msg, _k: status.append(msg), ErrorCounter(
                            __import__("logging").getLogger("test")))
        deadline = time.monotonic() + 20
        while not status and time.monotonic() < deadline:  # a status: the robot is subscribed
            time.sleep(0.05)
        assert status, procs.log("robot")
        for k in ("encoders", "scan", "camera"):
            for payload in (b"\x00garbage", b"", np.arange(10).tobytes()):
                session.put(keys.world_robot("default", "r1", k), payload)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and not any(
                s.counters.get("decode_errors", 0) >= 9 for s in status):
            time.sleep(0.1)
        sub.undeclare()
    assert robot.poll() is None, procs.log("robot")
    assert any(s.counters.get("decode_errors", 0) >= 9 for s in status), status[-1:]
    assert all(not s.sensors_ok for s in status)  # no world: the status says so
