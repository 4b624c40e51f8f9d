"""``boxpush robot ROBOT_CONFIG [ROBOT_CONFIG ...]`` (or ``--id ID --start x,y,theta``): a robot
process (several robots share one process and one Zenoh session when several files are given;
secured, each robot has its own session and identity, docs/security.md).

A robot knows only what its own configuration file says of it (robots/config.py: start pose,
nominal wheels, what it believes of its calibration and laser noise, footprint, the box
catalogue) and the label colours its camera calibration file gives (robots/label_calibration.py,
written by ``boxpush calibrate``; the packaged one when the file names none). It never reads the
world's scenario. With ``--id`` and ``--start`` and no file, the defaults of robots/config.py
apply, and the wheel separation comes from the encoder messages.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import logging
import math
import os
import threading

from protocol import keys
from protocol import messages as m
from protocol.errors import SetupError
from protocol.session import (Shutdown, add_zenoh_arguments, config_from_args,
                              credentials_from_args, open_session, setup_logging)

from . import config as robot_config
from . import label_calibration
from .core import RobotCore

log = logging.getLogger("boxpush.robot")


def _pose(text: str) -> tuple[float, float, float]:
    try:
        x, y, t = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected x,y,theta (m, m, rad), got {text!r}") from None
    if not all(math.isfinite(v) for v in (x, y, t)):
        raise argparse.ArgumentTypeError(f"start pose must be finite, got {text!r}")
    return (x, y, t)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(parser, identity="the robot id")
    parser.add_argument("robot_configs", nargs="*", metavar="ROBOT_CONFIG",
                        help="the robot's own configuration file (robots/config.py); several "
                             "run several robots in this one process, each with its own worker, "
                             "on one Zenoh session")
    parser.add_argument("--id", type=lambda s: keys.check_name(s, "robot id"),
                        help="robot id, with --start and no ROBOT_CONFIG")
    parser.add_argument("--start", type=_pose, metavar="X,Y,THETA",
                        help="start pose in map (m, m, rad), with --id and no ROBOT_CONFIG")
    parser.add_argument("--calibration", metavar="FILE",
                        help="camera calibration file (`boxpush calibrate`), instead of the one "
                             "the configuration names")
    parser.add_argument("--seed", type=int, default=None, help="seed of the robot's choices")
    parser.add_argument("--no-pacing", dest="paced", action="store_false",
                        help="ask the world not to wait for this robot (its acks say so); at "
                             "realtime factor >= 1 it may then fall behind, which its status shows")


def test_delay(robot_id: str, spec: str | None) -> float:
    """The per-message delay (s) that ``BOXPUSH_TEST_DELAY`` (``ID=SECONDS[,ID=SECONDS]``) gives
    this robot: a slow robot, for tests of what pacing guarantees. 0 when unset."""
    if not spec:
        return 0.0
    for item in spec.split(","):
        rid, sep, value = item.partition("=")
        try:
            delay = float(value)
        except ValueError:
            delay = -1.0
        if not sep or not math.isfinite(delay) or not 0 <= delay <= 1:
            raise SetupError(f"BOXPUSH_TEST_DELAY: expected ID=SECONDS (0-1 s), got {item!r}")
        if rid.strip() == robot_id:
            return delay
    return 0.0


def descriptions(args: argparse.Namespace) -> list[tuple[robot_config.RobotDescription, str]]:
    """``(description, the file it came from)`` of every robot this process runs."""
    if args.robot_configs:
        if args.id or args.start:
            raise SetupError("give ROBOT_CONFIG files, or --id and --start, not both")
        out = []
        for path in args.robot_configs:
            try:
                out.append((robot_config.load(path), path))
            except robot_config.ConfigError as e:
                raise SetupError(str(e)) from None
        ids = [d.id for d, _ in out]
        dup = [i for k, i in enumerate(ids) if i in ids[:k]]
        if dup:
            raise SetupError(f"robot {dup[0]!r} is configured twice")
        return out
    if not (args.id and args.start):
        raise SetupError("give a ROBOT_CONFIG file (`boxpush robot-config` writes one), or --id ID "
                         "and --start x,y,theta")
    return [(robot_config.RobotDescription(id=args.id, start_pose=args.start), "")]


def detector_for(desc: robot_config.RobotDescription, source: str, override: str | None):
    """The blob tracker for this robot's label colours, from its calibration file."""
    path = (override or robot_config.calibration_path(desc, source)
            or label_calibration.DEFAULT_FILE)
    try:
        return label_calibration.load(path).detector(desc.label_colours)
    except label_calibration.CalibrationError as e:
        raise SetupError(f"robot {desc.id}: {e}") from None


def make_core(desc: robot_config.RobotDescription, detector, seed: int | None, from_file: bool):
    """A function that builds the robot's core once its first encoder message is in (without a
    file, the wheel separation is the one the encoders state)."""
    cfg = robot_config.core_config(desc, seed)

    def make(first: m.Encoders) -> RobotCore:
        c = cfg
        if not from_file:
            c = dataclasses.replace(c, odometry=dataclasses.replace(
                c.odometry, wheel_separation_m=first.wheel_separation_m), wheel_radius_m=None)
        return RobotCore(c, detector)
    return make


def session_configs(args: argparse.Namespace, ids: list[str]) -> list:
    """The Zenoh configs for this process's robots: one shared session when not secured; when
    secured, one session per robot, each with its own identity (the robot id, from
    ``--credentials DIR``), since the router's ACL lets each identity speak only for itself."""
    creds = {rid: credentials_from_args(args, None if args.identity else rid) for rid in ids}
    if not any(c.secured for c in creds.values()):
        return [config_from_args(args)]
    if len(ids) > 1:
        certs, users = {c.cert for c in creds.values()}, {c.user for c in creds.values()}
        if min(len(certs), len(users)) < len(ids):
            raise SetupError(f"{len(ids)} robots in one secured process need one identity each "
                             "(each its own session): give --credentials DIR without --identity, "
                             "--tls-cert, --tls-key or --user (nor their BOXPUSH_* variables)")
    return [config_from_args(args, None if args.identity else rid) for rid in ids]


def run(args: argparse.Namespace) -> int:
    from .node import RobotNode

    setup_logging()
    robots = descriptions(args)
    delays = {d.id: test_delay(d.id, os.environ.get("BOXPUSH_TEST_DELAY")) for d, _ in robots}
    makers = {d.id: make_core(d, detector_for(d, src, args.calibration), args.seed, bool(src))
              for d, src in robots}
    ids = list(makers)
    confs = session_configs(args, ids)
    stop = Shutdown().install()
    with contextlib.ExitStack() as sessions:
        nodes = []
        try:
            for i, rid in enumerate(ids):
                if i < len(confs):  # one session for all, or one each
                    session = sessions.enter_context(open_session(confs[i]))
                nodes.append(RobotNode(session, args.fleet, rid, makers[rid], paced=args.paced,
                                       delay_s=delays[rid]))
                log.info("robot %s up (%s%s)", rid, "paced" if args.paced else "not paced",
                         f", test delay {delays[rid]:g} s per message" if delays[rid] else "")
            workers = [threading.Thread(target=n.run, args=(stop,), name=f"robot-{n.robot_id}")
                       for n in nodes[1:]]
            for w in workers:
                w.start()
            if nodes:
                nodes[0].run(stop)  # the first robot's worker is the main thread
            for w in workers:
                w.join()
        finally:
            stop.set()
            for n in nodes:
                n.close()
    log.info("robot%s %s stopped", "s" if len(ids) > 1 else "", ", ".join(ids))
    return 0
