"""``boxpush watch [KEYEXPR]``: print decoded boxpush messages live.

By default every message under ``boxpush/<fleet>/**``, one line each, except camera frames, scans,
encoder counts, the world's per-step ticks and the robots' acks (name a key expression to see
those). ``--poses`` shows only robot poses: on a terminal as a compact table redrawn as they
arrive, otherwise one line each; a robot's line gives its pose, its localisation state and its
sigmas (position along its most uncertain direction in m, heading in degrees). ``--goals`` shows
only the goals' statuses (``goals/*/status``: state, box, team, the map's error, the reason), one
line each. It ends on Ctrl-C,
after ``--count`` messages, or when its output is closed (``| head``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading

import zenoh

from protocol import codec, keys
from protocol import messages as m
from protocol.errors import SetupError
from protocol.session import Shutdown, add_zenoh_arguments, config_from_args, open_session

from .format import robot_pose_cells, summary, to_jsonable

NOISY = ("/camera", "/scan", "/encoders", "/tick", "/ack")  # 10-100 Hz per robot


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(parser)
    parser.add_argument("keyexpr", nargs="?", help="key expression (default boxpush/<fleet>/**)")
    parser.add_argument("--json", action="store_true", help="one JSON object per message")
    parser.add_argument("--count", type=int, default=0, help="exit after N messages")
    parser.add_argument("--poses", action="store_true", help="only the robot pose table")
    parser.add_argument("--goals", action="store_true", help="only the goals' statuses")


def run(args: argparse.Namespace) -> int:
    stop = Shutdown().install()
    if hasattr(sys.stdout, "reconfigure"):  # a sigma's plus-minus sign on a non-UTF-8 output
        sys.stdout.reconfigure(errors="backslashreplace")
    if args.poses and args.goals:
        raise SetupError("--poses and --goals: pick one")
    expr = args.keyexpr or (keys.all_robots(args.fleet, "pose") if args.poses
                            else keys.all_goal_status(args.fleet) if args.goals
                            else keys.everything(args.fleet))
    default_filter = args.keyexpr is None
    lock = threading.Lock()
    seen = [0]
    closed = [False]
    poses: dict[str, str] = {}

    def on_sample(sample: zenoh.Sample) -> None:
        if stop.is_set():
            return
        try:
            show(sample)
        except (BrokenPipeError, ValueError):  # the reader went away (| head): stop quietly
            closed[0] = True
            stop.set()

    def show(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if default_filter and key.endswith(NOISY):
            return
        try:
            msg = codec.decode(sample.payload.to_bytes())
        except codec.DecodeError as e:
            line = f"{key}: rejected: {e}"
            msg = None
        else:
            line = None
        with lock:
            if msg is None:
                print(json.dumps({"key": key, "error": line}) if args.json else line, flush=True)
            elif args.json:
                print(json.dumps({"key": key, "message": to_jsonable(msg, max_array=16)}),
                      flush=True)
            elif isinstance(msg, m.RobotPose) and args.poses and sys.stdout.isatty():
                poses[msg.robot_id] = (f"{msg.robot_id:<6s} t={msg.stamp:8.2f} "
                                       f"{robot_pose_cells(msg)}")
                sys.stdout.write("\x1b[2J\x1b[H" + "\n".join(poses[k] for k in sorted(poses)) + "\n")
                sys.stdout.flush()
            else:
                print(f"{key}: {summary(msg)}", flush=True)
            seen[0] += 1
            if args.count and seen[0] >= args.count:
                stop.set()

    with open_session(config_from_args(args)) as session:
        try:
            sub = session.declare_subscriber(expr, on_sample)
        except zenoh.ZError as e:
            raise SetupError(f"cannot subscribe to {expr!r}: {e}") from None
        stop.wait()
        sub.undeclare()
    if closed[0]:
        try:  # keep Python from complaining about the closed pipe at exit
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
    return 0
