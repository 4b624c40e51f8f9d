"""``boxpush world``: the world process over Zenoh (the only module of world_sim importing zenoh).

Publishes, on the keys of protocol/keys.py (docs/protocol.md):

* ``world/clock`` (:class:`~protocol.messages.Clock`, ``clock_rate_hz``), ``world/truth``
  (:class:`~protocol.messages.Truth`, ``truth_rate_hz``; evaluation only);
* per robot ``world/robots/<id>/encoders``, ``.../scan`` and ``.../camera`` at their rates. A
  camera frame is rendered only while its key has a subscriber (Zenoh matching status).

Subscribes to ``robots/*/cmd`` (:class:`~protocol.messages.WheelCommand`). A bad payload, a
command for an unknown robot or a command whose ``robot_id`` differs from its key is counted and
logged (rate-limited) and changes nothing. A robot without a command for ``command_timeout_s``
of sim time stops.

Time: the sim clock advances by the physics step. With ``--realtime-factor F > 0`` the loop
sleeps so that sim time runs ``F`` times wall time (if it cannot keep up it runs as fast as it can
and the clock's ``measured_factor`` says so); ``0`` runs as fast as possible. Every stamp is sim
seconds. SIGINT/SIGTERM end the loop, undeclare everything and close the session.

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

from protocol import keys
from protocol import messages as m
from protocol.frames import compose
from protocol.session import (
    ErrorCounter,
    MessagePublisher,
    Shutdown,
    add_zenoh_arguments,
    config_from_args,
    open_session,
    setup_logging,
    subscribe,
)

from . import scenario as scenario_mod
from .render import Fan, draw_world, write_png
from .sampler import Sampler
from .sensors.camera import render_camera
from .sensors.laser import true_ranges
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
    add_zenoh_arguments(parser)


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
    """The world's Zenoh edge: declares publishers and the command subscriber, runs the loop."""

    def __init__(self, session, world: World, fleet: str, realtime_factor: float,
                 source: str = "world") -> None:
        self.world, self.fleet, self.rtf = world, fleet, max(0.0, realtime_factor)
        self.sampler = Sampler(world, source)
        self.errors = ErrorCounter(log)
        self._lock = threading.Lock()
        self._pending: dict[str, tuple[float, float]] = {}
        self.stats = collections.Counter()
        ids = world.scenario.robot_ids
        self.pub_enc = {r: MessagePublisher(session, keys.encoders(fleet, r), m.Encoders) for r in ids}
        self.pub_scan = {r: MessagePublisher(session, keys.scan(fleet, r), m.Scan) for r in ids}
        self.pub_cam = {r: MessagePublisher(session, keys.camera(fleet, r), m.CameraFrame)
                        for r in ids}
        self.pub_truth = MessagePublisher(session, keys.truth(fleet), m.Truth)
        self.pub_clock = MessagePublisher(session, keys.clock(fleet), m.Clock)
        self.sub = subscribe(session, keys.all_robots(fleet, "cmd"), m.WheelCommand, self._on_cmd,
                             self.errors, handler_error_log=log)
        self._marks: collections.deque[tuple[float, float]] = collections.deque(maxlen=64)

    def _on_cmd(self, msg: m.WheelCommand, key: str) -> None:
        try:
            rid = keys.parse(key).ident
        except keys.KeyError_ as e:
            self.errors.add("cmd-bad-key", e)
            return
        if rid not in self.world.robots:
            self.errors.add("cmd-unknown-robot", ValueError(f"no robot {rid!r} in this world"))
            return
        if msg.robot_id != rid:
            self.errors.add("cmd-robot-mismatch",
                            ValueError(f"robot_id {msg.robot_id!r} on the key of {rid!r}"))
            return
        with self._lock:
            self._pending[rid] = (msg.left_m_s, msg.right_m_s)

    def _apply_commands(self) -> None:
        with self._lock:
            pending, self._pending = self._pending, {}
        for rid, (left, right) in pending.items():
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
        if s.clock_due:
            self.pub_clock.put(self.sampler.clock(self.rtf, self.measured_factor()))

    def measured_factor(self) -> float:
        now = time.monotonic()
        self._marks.append((now, self.world.time))
        while len(self._marks) > 2 and now - self._marks[0][0] > 2.0:
            self._marks.popleft()
        (w0, s0), (w1, s1) = self._marks[0], self._marks[-1]
        return (s1 - s0) / (w1 - w0) if w1 > w0 else 0.0

    def run(self, stop: Shutdown, duration_s: float | None = None) -> None:
        w = self.world
        wall0, sim0 = time.monotonic(), w.time
        next_stats = wall0 + STATS_EVERY_S
        end = None if duration_s is None else sim0 + duration_s - w.step_s / 2
        while not stop.is_set() and (end is None or w.time < end):
            self._apply_commands()
            w.step()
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

    def log_stats(self) -> None:
        log.info("sim t=%.2f s, factor %.2f, scans %d, frames %d (skipped %d), commands %d, "
                 "rejected %s", self.world.time, self.measured_factor(), self.stats["scans"],
                 self.stats["frames"], self.stats["frames_skipped"], self.stats["commands"],
                 self.errors.snapshot() or 0)

    def close(self) -> None:
        try:
            self.sub.undeclare()
        except Exception:  # already gone with the session
            pass
        for pubs in (self.pub_enc, self.pub_scan, self.pub_cam):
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
        node = WorldNode(session, world, args.fleet, args.realtime_factor, args.id)
        token = session.liveliness().declare_token(keys.alive(args.fleet, "world", args.id))
        log.info("world %s: %d robots, %d boxes, step %.3f s, realtime factor %g", sc.name,
                 len(sc.robots), len(sc.boxes), sc.step_s, args.realtime_factor)
        print("world ready", flush=True)
        try:
            node.run(stop, args.duration)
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
