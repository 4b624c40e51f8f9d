"""``boxpush robot --id ID [--id ID ...] [--scenario FILE | --start x,y,theta]``: a robot process
(several robots share one process and one Zenoh session when ``--id`` is repeated).

From the scenario the robot takes only what a real robot would know about itself: its start
pose, nominal wheel geometry and noise, speed limit, footprint, the laser's noise, and the box
size and face colours. It never reads the world's truth. With ``--start`` and no scenario,
the wheel geometry comes from the encoder messages and the rest from defaults.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import threading

from protocol import keys
from protocol import messages as m
from protocol.errors import SetupError
from protocol.session import (Shutdown, add_zenoh_arguments, config_from_args, open_session,
                              setup_logging)

from .core import RobotConfig, RobotCore, config_from_scenario, label_colours
from .odometry import OdometryParams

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
    add_zenoh_arguments(parser)
    parser.add_argument("--id", required=True, action="append",
                        type=lambda s: keys.check_name(s, "robot id"),
                        help="robot id (as in the scenario); repeat it to run several robots in "
                             "this one process, each with its own worker, on one Zenoh session")
    src = parser.add_mutually_exclusive_group()
    src.add_argument("--scenario", help="scenario TOML the robot takes its own parameters from")
    src.add_argument("--start", type=_pose, metavar="X,Y,THETA",
                     help="start pose in map (m, m, rad) when no scenario is given")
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


def core_config_factory(args: argparse.Namespace, robot_id: str):
    """``(faces, make)``: the box face colours, and a function that builds the RobotConfig of
    ``robot_id`` once the first encoder message is in."""
    if args.scenario:
        from world_sim.scenario import ScenarioError, load

        try:
            sc = load(args.scenario)
        except (OSError, ScenarioError, ValueError) as e:
            raise SetupError(f"scenario {args.scenario}: {e}") from None
        if robot_id not in {r.robot_id for r in sc.robots}:
            raise SetupError(f"robot {robot_id!r} is not in {args.scenario} "
                             f"(robots: {', '.join(r.robot_id for r in sc.robots)})")
        try:
            cfg = config_from_scenario(sc, robot_id, args.seed)
        except ValueError as e:
            raise SetupError(f"scenario {args.scenario}: {e}") from None
        return cfg.faces, lambda _first: cfg
    if args.start is None:
        raise SetupError("give --scenario FILE or --start x,y,theta")

    def make_from_start(first: m.Encoders) -> RobotConfig:
        return RobotConfig(robot_id=robot_id, start_pose=args.start,
                           odometry=OdometryParams(wheel_separation_m=first.wheel_separation_m,
                                                   k_left_m=1e-5, k_right_m=1e-5),
                           seed=args.seed or 0)
    return m.DEFAULT_FACE_COLOURS, make_from_start


def run(args: argparse.Namespace) -> int:
    from .blob import BlobDetector
    from .node import RobotNode

    setup_logging()
    ids = list(dict.fromkeys(args.id))
    if args.start is not None and len(ids) > 1:
        raise SetupError("--start gives one start pose: use --scenario for several robots")
    made = {rid: core_config_factory(args, rid) for rid in ids}
    delays = {rid: test_delay(rid, os.environ.get("BOXPUSH_TEST_DELAY")) for rid in ids}
    detectors: dict[tuple[str, ...], BlobDetector] = {}
    for faces, _ in made.values():
        colours = label_colours(faces)
        if colours not in detectors:
            detectors[colours] = BlobDetector.calibrated(colours)
    stop = Shutdown().install()
    with open_session(config_from_args(args)) as session:
        nodes = []
        try:
            for rid in ids:
                faces, make_config = made[rid]
                detector = detectors[label_colours(faces)]
                nodes.append(RobotNode(
                    session, args.fleet, rid,
                    lambda first, make=make_config, det=detector: RobotCore(make(first), det),
                    paced=args.paced, delay_s=delays[rid]))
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
