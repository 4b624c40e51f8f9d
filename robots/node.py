"""The robot process's Zenoh edge: sensors in, commands and estimates out.

Callbacks only decode and hand samples to one worker thread (encoders and scans through a
queue, camera frames through a latest-value slot, since a stale frame is worth nothing); the
worker runs :class:`robots.core.RobotCore` and publishes what it returns. A liveliness token
``boxpush/<fleet>/alive/robot/<id>`` tells the coordinator the robot is there.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable

from protocol import keys
from protocol import messages as m
from protocol.session import ErrorCounter, MessagePublisher, Shutdown, subscribe

from .core import RobotCore

log = logging.getLogger("boxpush.robot")
SILENCE_S = 2.0  # wall seconds without any sensor sample before the status says so


class RobotNode:
    def __init__(self, session, fleet: str, robot_id: str,
                 make_core: Callable[[m.Encoders], RobotCore]) -> None:
        self.session = session
        self.fleet = fleet
        self.robot_id = robot_id
        self.make_core = make_core
        self.core: RobotCore | None = None
        self.errors = ErrorCounter(log)
        self.q: queue.Queue = queue.Queue(maxsize=2000)
        self._frame: m.CameraFrame | None = None
        self._frame_lock = threading.Lock()
        self.pubs = {
            "cmd": MessagePublisher(session, keys.cmd(fleet, robot_id), m.WheelCommand),
            "pose": MessagePublisher(session, keys.pose(fleet, robot_id), m.RobotPose),
            "boxes": MessagePublisher(session, keys.boxes(fleet, robot_id), m.BoxObservations),
            "status": MessagePublisher(session, keys.status(fleet, robot_id), m.RobotStatus),
        }
        self.subs = [
            subscribe(session, keys.encoders(fleet, robot_id), m.Encoders,
                      lambda msg, _k: self._enqueue("encoders", msg), self.errors),
            subscribe(session, keys.scan(fleet, robot_id), m.Scan,
                      lambda msg, _k: self._enqueue("scan", msg), self.errors),
            subscribe(session, keys.camera(fleet, robot_id), m.CameraFrame, self._on_frame,
                      self.errors),
        ]
        self.token = session.liveliness().declare_token(keys.alive(fleet, "robot", robot_id))

    def _enqueue(self, kind: str, msg: m.Message) -> None:
        try:
            self.q.put_nowait((kind, msg))
        except queue.Full:
            self.errors.add("queue_full", RuntimeError(f"{kind} dropped: worker behind"))

    def _on_frame(self, msg: m.CameraFrame, _key: str) -> None:
        with self._frame_lock:
            self._frame = msg
        self._enqueue("camera", None)

    def _publish(self, out: list[m.Message]) -> None:
        for msg in out:
            match msg:
                case m.WheelCommand():
                    self.pubs["cmd"].put(msg)
                case m.RobotPose():
                    self.pubs["pose"].put(msg)
                case m.BoxObservations():
                    self.pubs["boxes"].put(msg)
                    log.info("observed %s", ", ".join(
                        f"{o.face or '?'} box at ({o.pose.x:.2f}, {o.pose.y:.2f})"
                        for o in msg.observations))
                case m.RobotStatus():
                    self.pubs["status"].put(msg)

    def _handle(self, kind: str, msg: m.Message | None) -> None:
        if kind == "camera":
            with self._frame_lock:
                msg, self._frame = self._frame, None
            if msg is None or self.core is None:
                return
            self._publish(self.core.on_camera(msg))
        elif kind == "encoders":
            if self.core is None:
                self.core = self.make_core(msg)
                self.core._seq["status"] = self.pubs["status"].next_seq()  # continue the count
                log.info("robot %s running from start pose %s", self.robot_id,
                         self.core.cfg.start_pose)
            self._publish(self.core.on_encoders(msg))
        elif kind == "scan" and self.core is not None:
            self._publish(self.core.on_scan(msg))

    def run(self, stop: Shutdown) -> None:
        last_data = time.monotonic()
        last_silent_status = 0.0
        while not stop.is_set():
            try:
                kind, msg = self.q.get(timeout=0.2)
            except queue.Empty:
                now = time.monotonic()
                if now - last_data > SILENCE_S and now - last_silent_status > 1.0:
                    last_silent_status = now
                    self._silent_status()
                continue
            last_data = time.monotonic()
            try:
                if self.core is not None:
                    self.core.decode_errors = self.errors.total
                self._handle(kind, msg)
            except Exception as e:  # a bug must not end the robot; it is counted and logged
                self.errors.add("worker", e)
                if self.errors.counts["worker"] == 1:  # the first with its traceback
                    log.exception("processing %s failed", kind)

    def _silent_status(self) -> None:
        fault = ("no sensor data from the world",)
        if self.core is not None:
            self.core.decode_errors = self.errors.total
            msg = self.core.status_message(extra_faults=fault)
        else:  # before the first encoder sample there is no core and no sim time yet
            msg = m.RobotStatus(stamp=0.0, seq=self.pubs["status"].next_seq(),
                                source=self.robot_id, robot_id=self.robot_id, state="waiting",
                                sensors_ok=False, counters={"decode_errors": self.errors.total},
                                faults=fault)
        self.pubs["status"].put(msg)

    def close(self) -> None:
        try:
            self.token.undeclare()
        except Exception:
            pass
        for s in self.subs:
            try:
                s.undeclare()
            except Exception:
                pass
