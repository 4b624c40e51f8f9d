"""The robot process's Zenoh edge: sensors in, commands and estimates out.

One subscriber on ``world/robots/<id>/*`` decodes and hands samples to one worker thread
(encoders, scans and the robot's ticks through one queue, in the order the world sent them;
camera frames through a latest-value slot, since a stale frame is worth nothing); the worker
runs :class:`robots.core.RobotCore` and publishes what it returns. The dispatcher's task
(``tasks/<id>``), the map's boxes (``map/boxes/*``) and the other robots' poses and task
phases (``robots/*/pose``, ``robots/*/task``: the neighbours its avoidance keeps clear of) reach
the worker through the same queue. A liveliness token
``boxpush/<fleet>/alive/robot/<id>`` tells the coordinator the robot is there.

Pacing (world_sim/pacing.py): once the worker has handled a tick, and so every sample the world
published to it up to then, and has published what they caused, it acks that stamp on
``robots/<id>/ack`` (when its queue is empty, or every ``ACK_EVERY_S`` wall seconds while it
works through a backlog), naming the last wheel command it sent. It acks 0 at start and repeats
its newest ack while idle, so a world started later still finds it. Its status carries ``lag_s``:
sim time from the newest tick heard to the newest handled.

A world restart (robots/timeline.py: a world's stamp going back more than ``restart_jump_s``
as it arrives): the old world's samples still queued are dropped unprocessed (taken out of the
queue there and then; one the worker already holds, or a frame, when it comes to it; ``stale``
in ``stats/robot/<id>``), the core resets at the new world's first sample, and the acks start
again from 0, so the robot answers the new world's ticks at once instead of after its backlog.
While one world runs every sample is handled, in order, however long the backlog.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import deque
from collections.abc import Callable

import zenoh

from protocol import keys
from protocol import messages as m
from protocol.session import ErrorCounter, MessagePublisher, Shutdown, serve_stats, subscribe

from .config import RobotConfig
from .core import RobotCore
from .timeline import Timeline, Verdict

log = logging.getLogger("boxpush.robot")
SILENCE_S = 2.0  # wall seconds without any sensor sample before the status says so
ACK_EVERY_S = 0.05  # wall seconds between acks while a backlog is worked through
ACK_REPEAT_S = 0.25  # wall seconds between repeats of the newest ack while idle


class RobotNode:
    def __init__(self, session, fleet: str, robot_id: str,
                 make_core: Callable[[m.Encoders], RobotCore], *, paced: bool = True,
                 delay_s: float = 0.0,
                 restart_jump_s: float = RobotConfig.restart_jump_s) -> None:
        self.session = session
        self.fleet = fleet
        self.robot_id = robot_id
        self.make_core = make_core
        self.paced = paced
        self.delay_s = delay_s  # test only: a slow robot (robots/cli.py, BOXPUSH_TEST_DELAY)
        self.core: RobotCore | None = None
        self.errors = ErrorCounter(log)
        self.q: queue.Queue = queue.Queue(maxsize=2000)
        self.timeline = Timeline(restart_jump_s)
        self._purged = 0  # a restarted world's samples taken out of the queue on arrival
        self._frame: tuple[int, m.CameraFrame] | None = None  # (its world, the frame)
        self._frame_lock = threading.Lock()
        self._newest_clock = 0.0  # written by the clock callback
        self._done = 0.0  # the newest clock stamp fully handled
        self._cmd_seq = -1
        self._last_ack = -1.0  # wall time
        self._phase = ""
        block = {"congestion_control": zenoh.CongestionControl.BLOCK}
        self.pubs = {
            "cmd": MessagePublisher(session, keys.cmd(fleet, robot_id), m.WheelCommand, **block),
            "pose": MessagePublisher(session, keys.pose(fleet, robot_id), m.RobotPose),
            "boxes": MessagePublisher(session, keys.boxes(fleet, robot_id), m.BoxObservations,
                                      **block),
            "status": MessagePublisher(session, keys.status(fleet, robot_id), m.RobotStatus),
            "ack": MessagePublisher(session, keys.ack(fleet, robot_id), m.SensorAck, **block),
            "task": MessagePublisher(session, keys.robot(fleet, robot_id, "task"),
                                     m.TaskProgress),
        }
        # One subscriber for all of this robot's world topics: it keeps the world's order
        # (samples of a step, then the step's tick), which separate subscribers would not.
        self.subs = [
            subscribe(session, keys.world_robot_all(fleet, robot_id),
                      {"encoders": m.Encoders, "scan": m.Scan, "camera": m.CameraFrame,
                       "tick": m.Clock}, self._on_world, self.errors),
            # The dispatcher's task and the shared map go through the worker's queue too.
            subscribe(session, keys.task(fleet, robot_id), m.Task,
                      lambda msg, _k: self._enqueue("task", msg), self.errors),
            subscribe(session, keys.all_map_boxes(fleet), m.FusedBox,
                      lambda msg, _k: self._enqueue("map_box", msg), self.errors,
                      on_delete=lambda k: self._enqueue("map_gone", keys.parse(k).ident)),
            # The other robots' poses and task phases: the neighbours its avoidance keeps
            # clear of (its own come back too, and are dropped here).
            subscribe(session, keys.all_robots(fleet, "pose"), m.RobotPose,
                      lambda msg, _k: self._neighbour("robot_pose", msg), self.errors),
            subscribe(session, keys.all_robots(fleet, "task"), m.TaskProgress,
                      lambda msg, _k: self._neighbour("robot_task", msg), self.errors),
        ]
        self.subs.append(serve_stats(session, keys.stats(fleet, "robot", robot_id),
                                     self.stats_doc))
        self.token = session.liveliness().declare_token(keys.alive(fleet, "robot", robot_id))
        self._ack()  # here, and paced or not, before the first sample

    def stats_doc(self) -> dict:
        """What ``get stats/robot/<id>`` answers: rejected payloads by kind and the depth of
        the worker's queue."""
        return {"rejected": self.errors.snapshot(), "queues": {"worker": self.q.qsize()},
                "sim_time_s": self._done, "world_restarts": self.timeline.world,
                "stale": self.timeline.stale + self._purged}

    def _enqueue(self, kind: str, msg: m.Message | None, world: int | None = None) -> None:
        """Queue for the worker; ``world``: the world a world's sample came from (None for the
        dispatcher's tasks and the map)."""
        try:
            self.q.put_nowait((kind, msg, world))
        except queue.Full:
            self.errors.add("queue_full", RuntimeError(f"{kind} dropped: worker behind"))

    def _neighbour(self, kind: str, msg: m.RobotPose | m.TaskProgress) -> None:
        if msg.robot_id != self.robot_id:
            self._enqueue(kind, msg)

    def _on_world(self, msg: m.Message, _key: str) -> None:
        kind = {m.CameraFrame: "camera", m.Clock: "clock", m.Scan: "scan"}.get(type(msg),
                                                                              "encoders")
        before = self.timeline.world
        world = self.timeline.heard(kind, msg.stamp)
        if world != before:
            self._purge(world)
        if kind == "camera":
            self._on_frame(msg, world)
        else:
            if kind == "clock":
                self._newest_clock = msg.stamp
            self._enqueue(kind, msg, world)

    def _purge(self, world: int) -> None:
        """Take the samples of worlds before ``world`` out of the worker's queue (the
        dispatcher's tasks and the map stay, in order): a queue full of a dead world's samples
        would otherwise refuse the new world's first ones."""
        with self.q.mutex:
            kept = deque(item for item in self.q.queue if item[2] is None or item[2] >= world)
            self._purged += len(self.q.queue) - len(kept)
            self.q.queue = kept
            self.q.not_full.notify_all()

    def _ack(self) -> None:
        self._last_ack = time.monotonic()
        ack = m.SensorAck(stamp=self._done, seq=self.pubs["ack"].next_seq(), source=self.robot_id,
                          robot_id=self.robot_id, cmd_seq=self._cmd_seq, paced=self.paced)
        self.pubs["ack"].put(ack)

    def _on_frame(self, msg: m.CameraFrame, world: int) -> None:
        with self._frame_lock:
            self._frame = (world, msg)
        self._enqueue("camera", None)

    def _publish(self, out: list[m.Message]) -> None:
        for msg in out:
            match msg:
                case m.WheelCommand():
                    self.pubs["cmd"].put(msg)
                    self._cmd_seq = msg.seq
                case m.RobotPose():
                    self.pubs["pose"].put(msg)
                case m.BoxObservations():
                    self.pubs["boxes"].put(msg)
                    log.info("observed %s", ", ".join(
                        f"{o.face or '?'} box at ({o.pose.x:.2f}, {o.pose.y:.2f})"
                        for o in msg.observations))
                case m.RobotStatus():
                    self.pubs["status"].put(msg)
                case m.TaskProgress():
                    if msg.phase != self._phase:
                        self._phase = msg.phase
                        log.info("task %s %s: %s%s", msg.goal_id or "-", msg.box_id or "-",
                                 msg.phase, f" ({msg.reason})" if msg.reason else "")
                    self.pubs["task"].put(msg)

    def _handle(self, kind: str, msg: m.Message | None, world: int | None) -> None:
        if kind == "camera":
            with self._frame_lock:
                frame, self._frame = self._frame, None
            if frame is None:
                return
            world, msg = frame
        if world is not None:
            verdict = self.timeline.take(world)
            if verdict is Verdict.STALE:  # the world it came from restarted since
                return
            if verdict is Verdict.NEW:
                self._world_restarted(msg.stamp)
        if kind == "clock":
            self._done = msg.stamp
            if self.q.empty() or time.monotonic() - self._last_ack >= ACK_EVERY_S:
                self._ack()
            return
        if kind == "camera":
            if self.core is not None:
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
        elif kind == "task" and self.core is not None:
            self._publish(self.core.on_task(msg))
        elif kind == "map_box" and self.core is not None:
            self._publish(self.core.on_map_box(msg))
        elif kind == "robot_pose" and self.core is not None:
            self.core.on_robot_pose(msg)
        elif kind == "robot_task" and self.core is not None:
            self.core.on_robot_task(msg)
        elif kind == "map_gone" and self.core is not None:
            self.core.tasks.on_map_removed(msg)

    def _world_restarted(self, stamp: float) -> None:
        """The first sample of a new world: the core forgets the old one, and the acks start
        again from 0 (the world's pacing takes this robot as one joining, paced once it has
        caught up)."""
        log.info("robot %s: the world restarted (sim t=%.2f s; %d samples of the old world "
                 "dropped unprocessed)", self.robot_id, stamp, self.timeline.stale + self._purged)
        self._done = 0.0
        if self.core is not None:
            self.core.world_restarted(stamp)

    def run(self, stop: Shutdown) -> None:
        last_data = time.monotonic()
        last_silent_status = 0.0
        while not stop.is_set():
            try:
                kind, msg, world = self.q.get(timeout=0.1)
            except queue.Empty:
                now = time.monotonic()
                if now - self._last_ack >= ACK_REPEAT_S:
                    self._ack()
                if now - last_data > SILENCE_S and now - last_silent_status > 1.0:
                    last_silent_status = now
                    self._silent_status()
                continue
            last_data = time.monotonic()
            if self.delay_s and not (world is not None and world < self.timeline.world):
                time.sleep(self.delay_s)  # (a sample of a restarted world costs nothing)
            try:
                if self.core is not None:
                    self.core.decode_errors = self.errors.total
                    self.core.lag_s = self._newest_clock - self._done
                self._handle(kind, msg, world)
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
