"""``boxpush world``: the world process over Zenoh (the only module of world_sim importing zenoh).

Publishes, on the keys of protocol/keys.py (docs/protocol.md):

* per robot ``world/robots/<id>/encoders``, ``.../scan`` and ``.../camera`` at their rates. A
  camera frame is rendered only while its key has a subscriber (Zenoh matching status);
* per robot ``world/robots/<id>/tick`` (:class:`~protocol.messages.Clock`) after every step,
  after that robot's samples (the pacing handshake); ``world/clock`` at ``clock_rate_hz``;
  ``world/truth`` (:class:`~protocol.messages.Truth`, ``truth_rate_hz``; evaluation only).

Subscribes to ``robots/*/cmd`` (:class:`~protocol.messages.WheelCommand`), ``robots/*/ack``
(:class:`~protocol.messages.SensorAck`) and the liveliness tokens. A bad payload, a message for
an unknown robot or one whose ``robot_id`` differs from its key is counted and logged
(rate-limited) and changes nothing. A robot without a command for ``command_timeout_s`` of sim
time stops.

With ``--test-commands`` (tests only) it also subscribes to ``world/test/teleport``
(:class:`~protocol.messages.Teleport`): the robot is put at the pose, at rest, right after the
first step at or after ``at_s`` (world_sim/teleport.py), before that step's samples. A teleport
for an unknown robot, or whose pose is not free when it is due, is refused, logged and counted.
Without the flag the key is not subscribed.

Time: the sim clock advances by the physics step. Before each step the world waits for its
paced robots (world_sim/pacing.py: never more than ``--pace-lag`` ahead of their acks, a stalled
robot dropped after ``--pace-timeout`` wall seconds) and applies the wheel commands whose effect
time (stamp + lag) has come. With ``--realtime-factor F > 0`` the loop also sleeps so that sim
time runs at most ``F`` times wall time (the clock's ``measured_factor`` says what it reached);
``0`` runs as fast as the paced robots allow. Every stamp is sim seconds. SIGINT/SIGTERM end the
loop, undeclare everything and close the session.

With ``--snapshot FILE`` and/or ``--camera-png [ROBOT=]FILE`` and no ``--duration``, the command
only renders the start state and exits, without Zenoh.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import logging
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from protocol import codec, keys
from protocol import messages as m
from protocol.frames import compose
from protocol.session import (
    ErrorCounter,
    MessagePublisher,
    Shutdown,
    add_zenoh_arguments,
    config_from_args,
    open_session,
    serve_stats,
    setup_logging,
    subscribe,
)

from . import scenario as scenario_mod
from .render import Fan, draw_world, write_png
from .pacing import DEFAULT_LAG_S, CommandQueue, Pacer
from .sampler import Sampler
from .sensors.camera import render_camera
from .sensors.laser import true_ranges
from .teleport import Teleport, TeleportQueue
from .world import World

log = logging.getLogger("boxpush.world")
STATS_EVERY_S = 10.0
MAX_LAG_S = 0.5  # wall seconds behind schedule before the pacing reference is reset


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default=str(scenario_mod.DEFAULT_SCENARIO), metavar="FILE",
                        help="scenario TOML (default scenarios/default.toml)")
    parser.add_argument("--realtime-factor", type=float, default=1.0, metavar="X",
                        help="sim seconds per wall second (default 1.0; 0 = as fast as possible)")
    parser.add_argument("--duration", type=float, default=None, metavar="SIM_S",
                        help="stop after this much sim time (default: run until SIGINT/SIGTERM)")
    parser.add_argument("--command-timeout", type=float, default=None, metavar="SIM_S",
                        help="stop a robot after this long without a wheel command (default: the "
                             "scenario's physics.command_timeout_s, 0.5 s)")
    parser.add_argument("--snapshot", metavar="FILE", help="write a top-down PNG of the world")
    parser.add_argument("--camera-png", action="append", default=[], metavar="[ROBOT=]FILE",
                        help="write a robot's camera frame as PNG (repeatable; no ROBOT= means "
                             "the first robot)")
    parser.add_argument("--id", default="world", type=lambda s: keys.check_name(s, "world id"),
                        help="source id stamped on every message (default world)")
    g = parser.add_argument_group("pacing (docs/design.md, Time)")
    g.add_argument("--pace-lag", type=float, default=DEFAULT_LAG_S, metavar="SIM_S",
                   help="most sim time the world runs ahead of a paced robot, and the delay "
                        f"before a wheel command takes effect (default {DEFAULT_LAG_S:g}: one "
                        "control period)")
    g.add_argument("--pace-timeout", type=float, default=5.0, metavar="WALL_S",
                   help="wall seconds a paced robot may hold the world before it is reported "
                        "stalled and no longer waited for (default 5)")
    g.add_argument("--await", dest="await_", action="append", default=[], metavar="ROLE/ID",
                   help="before the first step, wait for this process (robot/r1, "
                        "coordinator/coordinator; repeatable; robot/* for every robot)")
    g.add_argument("--await-timeout", type=float, default=60.0, metavar="WALL_S",
                   help="longest wait for --await (default 60); then the world starts anyway")
    g.add_argument("--hold", action="store_true",
                   help="after --duration, stay up (publishing nothing new) until stopped")
    parser.add_argument("--test-commands", action="store_true",
                        help="tests only: obey Teleport messages on world/test/teleport (kidnap "
                             "a robot at a given sim time)")
    add_zenoh_arguments(parser, identity="world")


def _camera_targets(specs: list[str], sc: scenario_mod.Scenario) -> list[tuple[str, Path]]:
    out = []
    for s in specs:
        rid, sep, path = s.partition("=")
        if not sep:
            rid, path = sc.robot_ids[0], s
        if rid not in sc.robot_ids:
            raise ValueError(f"--camera-png: no robot {rid!r} in the scenario (robots: "
                             f"{', '.join(sc.robot_ids)})")
        out.append((rid, Path(path)))
    return out


def _awaited(names: list[str], sc: scenario_mod.Scenario) -> list[str]:
    out = []
    for n in names:
        role, sep, ident = n.partition("/")
        if role == "robot" and ident == "*":
            out += [f"robot/{r}" for r in sc.robot_ids]
            continue
        if not sep or role not in keys.ROLES:
            raise ValueError(f"--await {n!r}: give ROLE/ID, ROLE one of {', '.join(keys.ROLES)}")
        keys.check_name(ident, "--await id")
        if role == "robot" and ident not in sc.robot_ids:
            raise ValueError(f"--await {n!r}: no robot {ident!r} in the scenario")
        out.append(n)
    return out


def write_pictures(world: World, snapshot: str | None, cameras: list[tuple[str, Path]]) -> None:
    """Top-down picture with every robot's (noise-free) laser fan, and camera frames, as PNG."""
    scene = world.scene()
    sc = world.scenario
    if snapshot:
        fans = []
        for i, r in enumerate(sc.robots):
            lp = compose(scene.robots[i].pose, r.laser_mount)
            rng = true_ranges(lp, scene, r.laser)
            fans.append(Fan(tuple(lp), r.laser.angles, rng, r.laser.range_max_m))
        log.info("snapshot: %s", write_png(snapshot, draw_world(scene, sc, fans)))
    for rid, path in cameras:
        i = sc.robot_ids.index(rid)
        cfg = sc.robots[i]
        pose = compose(scene.robots[i].pose, cfg.camera_mount)
        img = render_camera(pose, scene, cfg.camera, np.random.default_rng([sc.seed, i]))
        log.info("camera %s: %s", rid, write_png(path, img))


class WorldNode:
    """The world's Zenoh edge: declares publishers and subscribers, runs the paced loop."""

    def __init__(self, session, world: World, fleet: str, realtime_factor: float,
                 source: str = "world", pacer: Pacer | None = None,
                 test_commands: bool = False) -> None:
        self.world, self.fleet, self.rtf = world, fleet, max(0.0, realtime_factor)
        self.sampler = Sampler(world, source)
        self.errors = ErrorCounter(log)
        self.pacer = pacer or Pacer(step_s=world.step_s)
        self.commands = CommandQueue(self.pacer.lag_s, world.step_s)
        self.teleports = TeleportQueue(world.step_s)
        self.test_commands = test_commands
        self._cv = threading.Condition()
        self._others: set[str] = set()  # liveliness of roles other than robots: "coordinator/id"
        self.stats = collections.Counter()
        self.wait_wall_s = 0.0
        ids = world.scenario.robot_ids
        # Everything a robot's result depends on is sent reliably and never dropped for
        # congestion: a slow consumer slows the world instead (the pacing makes that rare).
        block = {"congestion_control": zenoh.CongestionControl.BLOCK}
        self.pub_enc = {r: MessagePublisher(session, keys.encoders(fleet, r), m.Encoders, **block)
                        for r in ids}
        self.pub_scan = {r: MessagePublisher(session, keys.scan(fleet, r), m.Scan, **block)
                         for r in ids}
        self.pub_cam = {r: MessagePublisher(session, keys.camera(fleet, r), m.CameraFrame, **block)
                        for r in ids}
        self.pub_tick = {r: MessagePublisher(session, keys.tick(fleet, r), m.Clock, **block)
                         for r in ids}
        self.pub_truth = MessagePublisher(session, keys.truth(fleet), m.Truth)
        self.pub_clock = MessagePublisher(session, keys.clock(fleet), m.Clock)
        self.subs = [
            subscribe(session, keys.all_robots(fleet, "cmd"), m.WheelCommand, self._on_cmd,
                      self.errors, handler_error_log=log),
            subscribe(session, keys.all_robots(fleet, "ack"), m.SensorAck, self._on_ack,
                      self.errors, handler_error_log=log),
            session.liveliness().declare_subscriber(keys.all_alive(fleet), self._on_alive,
                                                    history=True),
        ]
        if test_commands:
            self.subs.append(subscribe(session, keys.teleport(fleet), m.Teleport,
                                       self._on_teleport, self.errors, handler_error_log=log))
        self.subs.append(serve_stats(session, keys.stats(fleet, "world", source),
                                     self.stats_doc))
        self._marks: collections.deque[tuple[float, float]] = collections.deque(maxlen=256)

    # --- callbacks: check, then hand to the pacer under the lock --------------------------

    def _robot_of(self, key: str, msg, kind: str) -> str | None:
        try:
            rid = keys.parse(key).ident
        except keys.KeyError_ as e:
            self.errors.add(f"{kind}-bad-key", e)
            return None
        if rid not in self.world.robots:
            self.errors.add(f"{kind}-unknown-robot", ValueError(f"no robot {rid!r} in this world"))
            return None
        if msg.robot_id != rid:
            self.errors.add(f"{kind}-robot-mismatch",
                            ValueError(f"robot_id {msg.robot_id!r} on the key of {rid!r}"))
            return None
        return rid

    def _on_cmd(self, msg: m.WheelCommand, key: str) -> None:
        rid = self._robot_of(key, msg, "cmd")
        if rid is None:
            return
        with self._cv:
            if not self.commands.push(rid, msg.stamp, msg.seq, msg.left_m_s, msg.right_m_s,
                                      self.world.time):
                self.errors.add("cmd-future", ValueError(
                    f"{rid}: command stamped {msg.stamp:.2f} s, world at {self.world.time:.2f} s"))
            self.pacer.command(rid, msg.seq)
            self._cv.notify_all()

    def _on_ack(self, msg: m.SensorAck, key: str) -> None:
        rid = self._robot_of(key, msg, "ack")
        if rid is None:
            return
        with self._cv:
            self.pacer.ack(rid, msg.seq, msg.stamp, msg.cmd_seq, msg.paced)
            self._cv.notify_all()

    def _on_teleport(self, msg: m.Teleport, _key: str) -> None:
        if msg.robot_id not in self.world.robots:
            self._refuse_teleport(f"no robot {msg.robot_id!r} in this world")
            return
        tp = Teleport(msg.at_s, msg.robot_id, tuple(msg.pose.as_array()))
        with self._cv:
            self.teleports.push(tp)
        log.info("teleport of %s to (%.3f, %.3f, %.3f) from %s queued for sim t=%.2f s",
                 tp.robot_id, *tp.pose, msg.source, tp.at_s)

    def _refuse_teleport(self, why: str) -> None:
        with self._cv:  # from the callback thread and from the loop
            self.stats["teleports_refused"] += 1
            n = self.stats["teleports_refused"]
        log.warning("teleport refused (%d so far): %s", n, why)

    def _apply_teleports(self) -> None:
        """Right after a step: the teleports due now, before the step's samples."""
        with self._cv:
            due = self.teleports.due(self.world.time)
        for tp in due:
            try:
                self.world.teleport(tp.robot_id, tp.pose)
            except ValueError as e:
                self._refuse_teleport(f"at sim t={self.world.time:.2f} s: {e}")
                continue
            self.stats["teleports"] += 1
            log.info("teleported %s to (%.3f, %.3f, %.3f) at sim t=%.2f s", tp.robot_id,
                     *tp.pose, self.world.time)

    def _on_alive(self, sample) -> None:
        try:
            k = keys.parse(str(sample.key_expr))
        except keys.KeyError_:
            return
        up = sample.kind == zenoh.SampleKind.PUT
        with self._cv:
            if k.role == "robot":
                self.pacer.alive(k.ident, up)
            elif up:
                self._others.add(f"{k.role}/{k.ident}")
            else:
                self._others.discard(f"{k.role}/{k.ident}")
            self._cv.notify_all()

    # --- the loop ---------------------------------------------------------------------------

    def _log_pacing_events(self) -> None:
        for e in self.pacer.drain_events():
            log.info("pacing: %s", e)

    def _robot_up(self, rid: str) -> bool:
        """Alive, acking, and known to this session as a subscriber of its sensors: a sample
        published now reaches it (a liveliness token can arrive before the subscriptions)."""
        return self.pacer.ready(rid) and all(
            p[rid].matched for p in (self.pub_enc, self.pub_scan, self.pub_cam, self.pub_tick))

    def await_ready(self, names: list[str], timeout_s: float, stop: Shutdown) -> list[str]:
        """Wait (wall ``timeout_s`` at most) until each of ``names`` is up: ``robot/<id>``
        alive, acking and subscribed; any other ``role/<id>`` alive. Returns those missing."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while True:
                missing = [n for n in names if not (
                    self._robot_up(n.split("/", 1)[1]) if n.startswith("robot/")
                    else n in self._others)]
                left = deadline - time.monotonic()
                if not missing or left <= 0 or stop.is_set():
                    break
                self._cv.wait(min(left, 0.1))
        self._log_pacing_events()
        return missing

    def _wait_paced(self, stop: Shutdown) -> None:
        t0 = time.monotonic()
        with self._cv:
            while not stop.is_set() and self.pacer.blockers(self.world.time, time.monotonic()):
                self._cv.wait(0.05)
            due = self.commands.due(self.world.time)
        self.wait_wall_s += time.monotonic() - t0
        self._log_pacing_events()
        for rid, (left, right) in due.items():
            self.world.command(rid, left, right)
            self.stats["commands"] += 1

    def _publish(self) -> None:
        s = self.sampler.sample(want_camera=lambda rid: self.pub_cam[rid].matched)
        for msg in s.encoders:
            self.pub_enc[msg.robot_id].put(msg)
        for msg in s.scans:
            self.pub_scan[msg.robot_id].put(msg)
        for msg in s.frames:
            self.pub_cam[msg.robot_id].put(msg)
        self.stats["frames"] += len(s.frames)
        self.stats["frames_skipped"] += s.cameras_skipped
        self.stats["scans"] += len(s.scans)
        if s.truth is not None:
            self.pub_truth.put(s.truth)
        self._publish_clock(s.clock_due)

    def _publish_clock(self, shared: bool) -> None:
        """Every robot's tick (after its samples of this step), and the shared clock if due."""
        with self._cv:
            paced, stalled = self.pacer.paced, self.pacer.stalled
        factor = self.measured_factor()
        # One tick for every robot: each tick key gets one per step, so one sequence serves all.
        tick = self.sampler.clock(self.rtf, factor, self.pacer.lag_s, paced, stalled, tick=True)
        payload = codec.encode(tick)
        for pub in self.pub_tick.values():
            pub.put(tick, payload)
        if shared:
            self.pub_clock.put(self.sampler.clock(self.rtf, factor, self.pacer.lag_s, paced,
                                                  stalled))

    def measured_factor(self) -> float:
        now = time.monotonic()
        self._marks.append((now, self.world.time))
        while len(self._marks) > 2 and now - self._marks[0][0] > 2.0:
            self._marks.popleft()
        (w0, s0), (w1, s1) = self._marks[0], self._marks[-1]
        return (s1 - s0) / (w1 - w0) if w1 > w0 else 0.0

    def run(self, stop: Shutdown, duration_s: float | None = None, hold: bool = False) -> None:
        """Step until ``stop`` (or ``duration_s`` of sim time). With ``hold``, stay up after
        the duration (publishing nothing new) until ``stop``."""
        w = self.world
        wall0, sim0 = time.monotonic(), w.time
        next_stats = wall0 + STATS_EVERY_S
        end = None if duration_s is None else sim0 + duration_s - w.step_s / 2
        self._publish_clock(True)  # t = start: robots ack it, paced from the first step
        while not stop.is_set() and (end is None or w.time < end):
            self._wait_paced(stop)
            if stop.is_set():
                break
            w.step()
            if self.test_commands:
                self._apply_teleports()
            self._publish()
            now = time.monotonic()
            if self.rtf > 0:
                delay = wall0 + (w.time - sim0) / self.rtf - now
                if delay > 0:
                    stop.wait(delay)
                elif delay < -MAX_LAG_S:  # cannot keep up: run on from here, do not burst
                    wall0, sim0 = now, w.time
            if now >= next_stats:
                next_stats = now + STATS_EVERY_S
                self.log_stats()
        self.log_stats()
        if hold and not stop.is_set():
            self.pub_truth.put(self.sampler.truth())
            log.info("holding at sim t=%.2f s until stopped", w.time)
            stop.wait()

    def stats_doc(self) -> dict:
        """What ``get stats/world/<id>`` answers: rejected payloads by kind, the wheel
        commands waiting for their effect time, and the loop's counters."""
        with self._cv:
            pending = self.commands.pending()
            counters = dict(self.stats)
        return {"rejected": self.errors.snapshot(), "queues": {"commands": pending},
                "sim_time_s": self.world.time, "counters": counters}

    def log_stats(self) -> None:
        log.info("sim t=%.2f s, factor %.2f, scans %d, frames %d (skipped %d), commands %d, "
                 "waited %.1f s (wall) for paced robots %s, stalled %s, rejected %s",
                 self.world.time, self.measured_factor(), self.stats["scans"],
                 self.stats["frames"], self.stats["frames_skipped"], self.stats["commands"],
                 self.wait_wall_s, ",".join(self.pacer.paced) or "-",
                 ",".join(self.pacer.stalled) or "-", self.errors.snapshot() or 0)
        if self.test_commands:
            log.info("test commands: teleports %d, refused %d", self.stats["teleports"],
                     self.stats["teleports_refused"])

    def close(self) -> None:
        for s in self.subs:
            try:
                s.undeclare()
            except Exception:  # already gone with the session
                pass
        for pubs in (self.pub_enc, self.pub_scan, self.pub_cam, self.pub_tick):
            for p in pubs.values():
                p.undeclare()
        self.pub_truth.undeclare()
        self.pub_clock.undeclare()


def run(args: argparse.Namespace) -> int:
    setup_logging()
    try:
        sc = scenario_mod.load(args.scenario)
        cameras = _camera_targets(args.camera_png, sc)
        if args.realtime_factor < 0 or (args.duration is not None and args.duration <= 0):
            raise ValueError("--realtime-factor must be >= 0 and --duration > 0")
        pacer = Pacer(args.pace_lag, args.pace_timeout, sc.step_s)
        awaited = _awaited(args.await_, sc)
        if args.command_timeout is not None:
            if not args.command_timeout > 0:
                raise ValueError("--command-timeout must be > 0")
            sc = dataclasses.replace(sc, command_timeout_s=args.command_timeout)
    except ValueError as e:
        print(f"boxpush world: {e}", file=sys.stderr)
        return 2
    world = World(sc)
    if (args.snapshot or cameras) and args.duration is None:
        try:
            write_pictures(world, args.snapshot, cameras)
        except OSError as e:
            print(f"boxpush world: {e}", file=sys.stderr)
            return 1
        return 0
    stop = Shutdown().install()
    with open_session(config_from_args(args)) as session:
        node = WorldNode(session, world, args.fleet, args.realtime_factor, args.id, pacer,
                         test_commands=args.test_commands)
        token = session.liveliness().declare_token(keys.alive(args.fleet, "world", args.id))
        log.info("world %s: %d robots, %d boxes, step %.3f s, realtime factor %g, pace lag "
                 "%g s", sc.name, len(sc.robots), len(sc.boxes), sc.step_s, args.realtime_factor,
                 args.pace_lag)
        if args.test_commands:
            log.warning("test commands on: teleports on %s are obeyed", keys.teleport(args.fleet))
        print("world ready", flush=True)
        try:
            if awaited:
                missing = node.await_ready(awaited, args.await_timeout, stop)
                if missing:
                    log.warning("starting without %s (not up after %g s)", ", ".join(missing),
                                args.await_timeout)
            node.run(stop, args.duration, hold=args.hold)
        finally:
            token.undeclare()
            node.close()
    if args.snapshot or cameras:
        try:
            write_pictures(world, args.snapshot, cameras)
        except OSError as e:
            print(f"boxpush world: {e}", file=sys.stderr)
            return 1
    log.info("world stopped at sim t=%.2f s", world.time)
    return 0
