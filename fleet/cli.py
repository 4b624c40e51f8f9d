"""The ``boxpush`` command: one subcommand per role and tool.

Each subcommand lives in a module exposing ``add_arguments(parser)`` and ``run(args) -> int``;
modules are imported only when their subcommand runs, so ``boxpush --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help). Only roles that exist are listed.
COMMANDS: dict[str, tuple[str, str]] = {
    "router": ("fleet.router", "run a Zenoh router (a Python session in router mode)"),
    "fleet": ("fleet.launch", "run the whole fleet locally: router, world, coordinator, robots"),
    "watch": ("fleet.watch", "print decoded boxpush messages live"),
    "view": ("viewer.view", "serve a live web page of the fleet: robots, map boxes, goals, "
                            "scans and camera frames"),
    "map": ("fleet.mapquery", "ask the coordinator for the shared box map once"),
    "goal": ("fleet.goal_cli", "ask the fleet to move a box (put), see the goals (list), "
                               "withdraw one (cancel)"),
    "world": ("world_sim.node", "run the pymunk world: sensors, ground truth and clock over Zenoh"),
    "robot": ("robots.cli", "run one robot: odometry, blob tracking, laser box fit, behaviour"),
    "coordinator": ("coordinator.node", "fuse every robot's box observations into the shared map"),
    "robot-config": ("fleet.robot_config",
                     "write a simulated robot's own configuration file from a scenario"),
    "calibrate": ("fleet.calibrate", "learn the label colours from a running world's camera "
                                     "frames; write the robots' calibration file"),
    "record": ("recording.record", "record every boxpush message into an MCAP file (raw msgpack "
                                   "per key, and Foxglove views)"),
    "replay": ("recording.replay", "publish a recording's raw messages again, paced by sim time"),
    "certs": ("fleet.certs", "make a secured fleet's CA, certificates, passwords and router ACL "
                             "(offline)"),
    "paper": ("robots.paper", "reproduce the 2008 paper's worked example (two laser points -> box)"),
}

# `boxpush bench NAME`: name -> (module, one-line help).
BENCHES: dict[str, tuple[str, str]] = {
    "world": ("bench.world", "world simulator: cost per robot of physics, scans and camera frames"),
    "fusion": ("bench.fusion", "fused box map vs single robots: RMSE and NEES consistency"),
    "accuracy": ("bench.accuracy", "laser box fit vs the Cramer-Rao bound and the paper's method"),
    "pipeline": ("bench.pipeline", "cost of odometry, blob detection and the laser box fit"),
    "codec": ("bench.codec", "encode/decode cost per message type and messages per second"),
    "latency": ("bench.latency", "real processes: scan -> robot observation -> fused map, wall ms"),
    "fleet": ("bench.fleet", "real processes: robots held at realtime factor 1, sim speed at 0"),
    "localise": ("bench.localise", "how well each robot knows where it is: pose error, NEES, "
                                   "jumps, kidnap recovery, time per scan"),
    "record": ("bench.record", "real processes: boxpush record beside a fleet: messages lost "
                               "(by seq), its CPU, file size"),
    "fuzz": ("bench.fuzz", "real processes: malformed payloads on every subscribed key; every "
                           "one counted, none crashes, the fleet still works"),
    "soak": ("bench.soak", "real processes flat out for N wall minutes: RSS and queue depth "
                           "slopes per process, seq gaps per key kind"),
    "push": ("bench.push", "goals delivered within tolerance, time to deliver, contacts, "
                           "planning cost per tick, pushing force"),
}


class DefaultsFormatter(argparse.HelpFormatter):
    """Shows an option's default unless its help already says it or there is none."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if ("default" in text or not action.option_strings
                or action.default in (None, False, argparse.SUPPRESS)):
            return text
        return f"{text} (default: %(default)s)"


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="boxpush",
        description="Multi-robot box perception over Eclipse Zenoh.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    wanted = argv[0] if argv else None
    for name, (module, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_,
                           formatter_class=DefaultsFormatter)
        if name == wanted:
            mod = importlib.import_module(module)
            mod.add_arguments(p)
            p.set_defaults(func=mod.run)
    if BENCHES:
        pb = sub.add_parser("bench", help="run a benchmark (tables, or JSON with --json)")
        bsub = pb.add_subparsers(dest="bench", metavar="BENCH", required=True)
        bwanted = argv[1] if wanted == "bench" and len(argv) > 1 else None
        for name, (module, help_) in BENCHES.items():
            p = bsub.add_parser(name, help=help_, description=help_,
                                formatter_class=DefaultsFormatter)
            if name == bwanted:
                mod = importlib.import_module(module)
                mod.add_arguments(p)
                p.set_defaults(func=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.error(f"nothing to run for {argv!r}")
    from protocol.session import run_command

    return run_command(f"boxpush {args.command}", func, args)


if __name__ == "__main__":
    sys.exit(main())
