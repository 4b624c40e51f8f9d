"""``boxpush calibrate [--robot ID ...] [--frames N] [-o FILE]``: learn the label colours from a
running world's camera frames and write the calibration file robots load (robots/
label_calibration.py explains the method).

It subscribes to ``world/robots/<id>/camera`` (every robot's camera when no ``--robot`` is
given; the world renders a camera only while someone subscribes), keeps ``--frames`` frames
(at least ``--every`` sim seconds apart per camera, so a still camera's frames differ in noise
only), learns each colour's statistics and writes them. Fewer frames than that within
``--timeout`` is an error, as is (with ``--expect red,green``) a colour that was not seen
(exit 2). Typical use, with the calibration world::

    boxpush world --scenario scenarios/calibration.toml &
    boxpush calibrate -o labels.toml
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from pathlib import Path

from protocol import keys
from protocol import messages as m
from protocol.errors import SetupError
from protocol.session import (ErrorCounter, add_zenoh_arguments, config_from_args, open_session,
                              subscribe)
from robots.label_calibration import CalibrationError, dumps, learn

log = logging.getLogger("boxpush.calibrate")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(parser)
    parser.add_argument("--robot", action="append", default=[],
                        type=lambda s: keys.check_name(s, "robot id"),
                        help="take frames from this robot's camera (repeat; default every camera)")
    parser.add_argument("--frames", type=int, default=30, help="frames to learn from")
    parser.add_argument("--every", type=float, default=0.2,
                        help="sim seconds between two frames kept from one camera")
    parser.add_argument("--timeout", type=float, default=60.0,
                        help="wall seconds to wait for the frames")
    parser.add_argument("--expect", default="",
                        help="comma-separated colours that must be seen (e.g. red,green)")
    parser.add_argument("-o", "--output", default="-",
                        help="calibration file to write ('-': standard output)")


class FrameCollector:
    """Keeps frames, at least ``every_s`` sim seconds apart per camera, up to ``n``."""

    def __init__(self, n: int, every_s: float) -> None:
        self.n, self.every_s = n, every_s
        self.frames: list = []
        self.last: dict[str, float] = {}
        self.done = threading.Event()
        self.lock = threading.Lock()

    def add(self, msg: m.CameraFrame, _key: str = "") -> None:
        with self.lock:
            last = self.last.get(msg.robot_id)
            if len(self.frames) >= self.n or (last is not None
                                              and 0 <= msg.stamp - last < self.every_s):
                return
            self.last[msg.robot_id] = msg.stamp
            self.frames.append(msg.image)
            if len(self.frames) >= self.n:
                self.done.set()


def run(args: argparse.Namespace) -> int:
    if args.frames < 1 or not args.every >= 0 or not args.timeout > 0:
        raise SetupError("--frames must be >= 1, --every >= 0 and --timeout > 0")
    expect = tuple(c.strip() for c in args.expect.split(",") if c.strip())
    key_list = ([keys.camera(args.fleet, r) for r in args.robot] if args.robot
                else [keys.cameras_all(args.fleet)])
    got = FrameCollector(args.frames, args.every)
    errors = ErrorCounter(log)
    t0 = time.monotonic()
    with open_session(config_from_args(args)) as session:
        subs = [subscribe(session, k, m.CameraFrame, got.add, errors) for k in key_list]
        got.done.wait(args.timeout)
        for s in subs:
            s.undeclare()
    with got.lock:
        frames = list(got.frames)
    if not frames:
        raise SetupError(f"no camera frame on {', '.join(key_list)} within {args.timeout:g} s: "
                         "is a world running (and --fleet, --connect right)?")
    if len(frames) < args.frames:
        raise SetupError(f"only {len(frames)} of {args.frames} frames on {', '.join(key_list)} "
                         f"within {args.timeout:g} s: give more --timeout, or fewer --frames")
    try:
        cal = learn(frames, expect, source=", ".join(key_list))
    except CalibrationError as e:
        raise SetupError(str(e)) from None
    text = dumps(cal, f"boxpush camera label calibration: `boxpush calibrate` learnt it from "
                      f"{len(frames)} frames of\n{', '.join(key_list)} "
                      f"({time.monotonic() - t0:.1f} s). robots/label_calibration.py reads it.")
    if args.output == "-":
        sys.stdout.write(text)
    else:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_text(text, encoding="utf-8")
        learnt = ", ".join(f"{c.name} {c.hue_mean:.1f}+-{c.hue_sigma:.1f}" for c in cal.colours)
        print(f"calibrate: {learnt} from {len(frames)} frames -> {args.output}", file=sys.stderr)
    return 0
