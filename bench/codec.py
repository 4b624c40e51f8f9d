"""``boxpush bench codec``: what encoding and decoding each boxpush message costs.

For every message type in :data:`protocol.messages.MESSAGE_TYPES`, one realistic instance built
with the message dataclasses (a 361-beam scan and a 320x240 frame from the world's sensor models,
the default scenario's truth with 3 robots and 4 boxes, one box observation, a map of 10 boxes,
...). Per type: the payload's size in bytes, medians (and 90th percentiles) of wall time over
repeated calls in this process of :func:`protocol.codec.encode` (dataclass to wire map, msgpack)
and :func:`protocol.codec.decode` (msgpack, then every field checked and the dataclasses built),
and the messages per second one core could encode and decode, ``1e6 / (encode + decode)``.

**Baseline**: plain ``msgpack.packb`` / ``msgpack.unpackb`` (same options as the codec) of the
same wire map, prepared once, with no conversion and no validation: the floor a msgpack codec
cannot go under. ``ratio`` is ours over the baseline, encode plus decode; what is above 1 is the
price of the dataclass conversion and of the checks.

The machine is shared: run it on an idle machine for the figures (``os.getloadavg`` is printed
with them).
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Callable

import msgpack
import numpy as np

from bench.pipeline import timed
from protocol import messages as m
from protocol.codec import decode, encode
from protocol.schema import record_to_wire
from world_sim.scene import Box, Robot, Scene, arena_walls
from world_sim.sensors.camera import CameraSpec, intrinsics, render_camera
from world_sim.sensors.laser import LaserSpec, simulate_scan

# The default scenario's boxes and three robots in its 10 m x 8 m arena.
BOXES = (("b1", (3.0, 2.0, 0.0)), ("b2", (7.5, 2.0, 1.5708)), ("b3", (6.5, 6.0, 0.3)),
         ("b4", (2.5, 6.0, -0.6)))
ROBOTS = (("r1", (1.2, 2.1, -0.05)), ("r2", (8.5, 4.0, 2.8)), ("r3", (4.0, 4.5, 1.2)))
LASER_MOUNT = (0.1, 0.0, 0.0)
CAMERA_MOUNT = (0.15, 0.0, 0.0)
STAMP = 42.5


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--repeat", type=int, default=2000,
                        help="timed calls per message type and operation (default 2000)")
    parser.add_argument("--json", action="store_true", help="print a JSON document")


def _cov(rng: np.random.Generator, sx: float, sy: float, st: float) -> np.ndarray:
    """A full (correlated) covariance with standard deviations ``sx``, ``sy``, ``st``."""
    s = np.diag([sx, sy, st])
    c = rng.uniform(-0.5, 0.5, 3)
    corr = np.array([[1.0, c[0], c[1]], [c[0], 1.0, c[2]], [c[1], c[2], 1.0]])
    while np.linalg.eigvalsh(corr).min() <= 0.05:  # keep it positive definite
        corr = 0.5 * (corr + np.eye(3))
    return s @ corr @ s


def _posecov(rng, p, sx=0.02, sy=0.02, st=0.01) -> m.PoseCov:
    return m.PoseCov.from_arrays(p, _cov(rng, sx, sy, st))


def _pose2d(p) -> m.Pose2D:
    return m.Pose2D.from_array(p)


def _scene() -> Scene:
    return Scene(walls=arena_walls(10.0, 8.0),
                 boxes=tuple(Box(pose=p, box_id=b) for b, p in BOXES),
                 robots=tuple(Robot(pose=p, robot_id=r) for r, p in ROBOTS), stamp=STAMP)


def _builders() -> dict[str, tuple[str, Callable[[], m.Message]]]:
    """Message class name -> (description, a function building the instance)."""
    rng = np.random.default_rng(7)
    scene = _scene()
    r1 = ROBOTS[0][1]
    head = {"stamp": STAMP, "seq": 425, "source": "world"}
    robot = {"stamp": STAMP, "seq": 425, "source": "r1", "robot_id": "r1"}
    lspec = LaserSpec()
    cspec = CameraSpec(pixel_noise_sigma=2.0)
    robot_ids = tuple(r for r, _ in ROBOTS)

    def scan() -> m.Scan:
        pose = (r1[0] + LASER_MOUNT[0], r1[1], r1[2])
        ranges = simulate_scan(pose, scene, lspec, np.random.default_rng(1))
        return m.Scan(**head, robot_id="r1", frame_id="r1/laser", mount=_pose2d(LASER_MOUNT),
                      angle_min_rad=lspec.angle_min_rad, angle_max_rad=lspec.angle_max_rad,
                      angle_increment_rad=lspec.angle_increment_rad,
                      range_min_m=lspec.range_min_m, range_max_m=lspec.range_max_m,
                      ranges=ranges)

    def frame() -> m.CameraFrame:
        pose = (r1[0] + CAMERA_MOUNT[0], r1[1], r1[2])
        image = render_camera(pose, scene, cspec, np.random.default_rng(2))
        fx, fy, cx, cy = intrinsics(cspec)
        return m.CameraFrame(**head, robot_id="r1", frame_id="r1/camera",
                             mount=_pose2d(CAMERA_MOUNT), mount_height_m=cspec.mount_height_m,
                             width=cspec.width, height=cspec.height, fx=fx, fy=fy, cx=cx, cy=cy,
                             image=image)

    def truth() -> m.Truth:
        return m.Truth(
            **head,
            robots=tuple(m.TruthRobot(robot_id=r.robot_id, pose=_pose2d(r.pose),
                                      radius_m=r.radius_m) for r in scene.robots),
            boxes=tuple(m.TruthBox(box_id=b.box_id, pose=_pose2d(b.pose), length_m=b.length_m,
                                   width_m=b.width_m, faces=tuple(b.faces))
                        for b in scene.boxes))

    def observations() -> m.BoxObservations:
        obs = m.BoxObservation(
            pose=_posecov(rng, (3.01, 1.98, 0.02), 0.03, 0.03, 0.02),
            relative=_posecov(rng, (1.8, 0.05, 0.07), 0.01, 0.01, 0.015),
            robot_pose=_posecov(rng, r1, 0.02, 0.02, 0.01),
            face="blue", n_faces=2, n_points=57, residual_m=0.0093, method="rect-ml")
        return m.BoxObservations(**robot, observations=(obs,))

    def status() -> m.Message:
        names = ("scans", "frames", "encoders", "blobs", "observations", "dropped_stale",
                 "time_jumps", "world_restarts", "encoder_glitches", "decode_errors")
        return m.RobotStatus(**robot, state="measure", sensors_ok=False,
                      counters={k: 100 + 37 * i for i, k in enumerate(names)},
                      latency_s=0.0021, faults=("camera: no frame for 1.2 s",), lag_s=0.03)

    def fused(i: int) -> m.FusedBox:
        return m.FusedBox(
            stamp=STAMP - 0.1 * i, seq=100 + i, source="coordinator", box_id=f"t{i + 1}",
            pose=_posecov(rng, (1.0 + 0.8 * i, 1.0 + 0.6 * i, -3.0 + 0.6 * i), 0.01, 0.01, 0.01),
            state="confirmed" if i < 8 else "tentative", robots=robot_ids[:1 + i % 3],
            n_observations=3 + 2 * i, faces=("red", "blue")[:1 + i % 2], heading_known=i % 2 == 1)

    return {
        "Clock": ("a tick, 3 robots paced", lambda: m.Clock(
            **head, realtime_factor=1.0, measured_factor=0.98, step_s=0.01,
            pace_lag_s=0.04, paced=robot_ids, stalled=())),
        "Encoders": ("two wheels", lambda: m.Encoders(
            **head, robot_id="r1", left_ticks=104_857, right_ticks=101_233, ticks_per_rev=2048,
            wheel_radius_m=0.05, wheel_separation_m=0.3)),
        "Scan": (f"{lspec.n_beams} beams", scan),
        "CameraFrame": (f"{cspec.width}x{cspec.height} bgr8", frame),
        "Truth": (f"{len(ROBOTS)} robots, {len(BOXES)} boxes", truth),
        "Teleport": ("one robot, a pose", lambda: m.Teleport(
            stamp=STAMP, seq=3, source="test", robot_id="r1",
            pose=m.Pose2D(x=3.2, y=4.1, theta=1.2), at_s=150.0)),
        "WheelCommand": ("two speeds", lambda: m.WheelCommand(**robot, left_m_s=0.21,
                                                              right_m_s=0.25)),
        "RobotPose": ("pose + covariance", lambda: m.RobotPose(
            **robot, pose=_posecov(rng, r1), linear_m_s=0.23, angular_rad_s=0.13)),
        "BoxObservations": ("1 observation", observations),
        "RobotStatus": ("10 counters, 1 fault", status),
        "SensorAck": ("one robot's progress", lambda: m.SensorAck(
            **robot, cmd_seq=424, paced=True)),
        "FusedBox": ("1 box", lambda: fused(0)),
        "BoxMap": ("10 boxes, 3 robots", lambda: m.BoxMap(
            stamp=STAMP, seq=77, source="coordinator", boxes=tuple(fused(i) for i in range(10)),
            robots_alive=robot_ids, robots_gone=())),
        "Goal": ("a box by where it is", lambda: m.Goal(
            stamp=0.0, seq=9, source="goal-cli", goal_id="g1", near=(3.0, 2.0),
            pose=m.Pose2D(x=5.5, y=2.0, theta=0.0))),
        "GoalStatus": ("a team of 2 pushing", lambda: m.GoalStatus(
            stamp=STAMP, seq=12, source="coordinator", goal_id="g1", state="pushing",
            box_id="t1", pose=m.Pose2D(x=5.5, y=2.0, theta=0.0), robots=robot_ids[:2],
            needs_robots=2, error_m=1.2, heading_error_deg=3.0)),
        "Task": ("slot 1 of 2", lambda: m.Task(
            stamp=STAMP, seq=5, source="coordinator", robot_id="r2", goal_id="g1", box_id="t1",
            box_pose=m.Pose2D(x=3.0, y=2.0, theta=0.0),
            box_size=m.BoxSize(box_type="1x0_5", length_m=1.0, width_m=0.5),
            target=m.Pose2D(x=5.5, y=2.0, theta=0.0), team=robot_ids[:2], slot=1)),
        "TaskProgress": ("pushing, 1 box kind", lambda: m.TaskProgress(
            **robot, goal_id="g1", box_id="t1", phase="push", box_seen=True,
            box_pose=m.Pose2D(x=3.4, y=2.0, theta=0.01), push_force_n=78.48,
            box_loads_n={"1x0_5": 24.525})),
    }


def instances() -> dict[type[m.Message], tuple[str, m.Message]]:
    """One realistic instance per message type, in MESSAGE_TYPES order:
    ``{class: (description, message)}``."""
    builders = _builders()
    missing = [t.__name__ for t in m.MESSAGE_TYPES if t.__name__ not in builders]
    if missing:
        raise RuntimeError(f"no benchmark instance for {', '.join(missing)}")
    out = {}
    for t in m.MESSAGE_TYPES:
        what, build = builders[t.__name__]
        msg = build()
        if type(msg) is not t:
            raise RuntimeError(f"the {t.__name__} instance is a {type(msg).__name__}")
        out[t] = (what, msg)
    return out


def wire(msg: m.Message) -> dict:
    """The map :func:`protocol.codec.encode` packs: header and fields in their wire form."""
    return {"schema": msg.SCHEMA, "version": msg.VERSION, **record_to_wire(msg)}


def _pack(body: dict) -> bytes:
    return msgpack.packb(body, use_bin_type=True)


def _unpack(payload: bytes) -> dict:
    return msgpack.unpackb(bytes(payload), raw=False, strict_map_key=True, use_list=True)


def measure(repeat: int) -> dict:
    """Every message type's row (see the module docstring) and the machine's load."""
    rows = []
    for cls, (what, msg) in instances().items():
        payload = encode(msg)
        body = wire(msg)
        if decode(payload, cls) != msg:
            raise RuntimeError(f"{cls.SCHEMA} does not survive encode/decode")
        if _pack(body) != payload or _unpack(payload) != body:
            raise RuntimeError(f"{cls.SCHEMA}: the baseline does not see the codec's payload")
        enc = timed(lambda: encode(msg), repeat)
        dec = timed(lambda: decode(payload, cls), repeat)
        benc = timed(lambda: _pack(body), repeat)
        bdec = timed(lambda: _unpack(payload), repeat)
        ours = enc["median_us"] + dec["median_us"]
        base = benc["median_us"] + bdec["median_us"]
        rows.append({
            "type": cls.__name__, "schema": cls.SCHEMA, "instance": what, "bytes": len(payload),
            "encode_median_us": enc["median_us"], "encode_p90_us": enc["p90_us"],
            "decode_median_us": dec["median_us"], "decode_p90_us": dec["p90_us"],
            "msgs_per_s": 1e6 / ours,
            "baseline": "msgpack packb/unpackb",
            "baseline_pack_median_us": benc["median_us"], "baseline_pack_p90_us": benc["p90_us"],
            "baseline_unpack_median_us": bdec["median_us"],
            "baseline_unpack_p90_us": bdec["p90_us"],
            "baseline_msgs_per_s": 1e6 / base,
            "encode_ratio": enc["median_us"] / benc["median_us"],
            "decode_ratio": dec["median_us"] / bdec["median_us"],
            "ratio": ours / base,
        })
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return {"repeat": repeat, "cpu_count": os.cpu_count(), "loadavg": list(load),
            "msgpack": ".".join(map(str, msgpack.version)), "rows": rows}


def _rate(v: float) -> str:
    """A rate in 6 characters: 745, 23.4k, 1.25M."""
    if v < 1e3:
        return f"{v:.0f}"
    return f"{v / 1e3:.1f}k" if v < 1e6 else f"{v / 1e6:.2f}M"


def table(res: dict) -> str:
    head = (f"{'type':<15} {'instance':<20} {'bytes':>6} {'encode':>6} {'p90':>6} {'decode':>6} "
            f"{'p90':>6} {'msg/s':>6}  {'pack':>5} {'unpack':>6} {'ratio':>5}")
    unit = (f"{'':<15} {'':<20} {'':>6} {'us':>6} {'us':>6} {'us':>6} {'us':>6} {'':>6}  "
            f"{'us':>5} {'us':>6}")
    lines = [head, unit, "-" * len(head)]
    for r in res["rows"]:
        lines.append(
            f"{r['type']:<15} {r['instance']:<20} {r['bytes']:6d} {r['encode_median_us']:6.1f} "
            f"{r['encode_p90_us']:6.1f} {r['decode_median_us']:6.1f} {r['decode_p90_us']:6.1f} "
            f"{_rate(r['msgs_per_s']):>6}  {r['baseline_pack_median_us']:5.1f} "
            f"{r['baseline_unpack_median_us']:6.1f} {r['ratio']:5.1f}")
    la = res["loadavg"]
    lines += [
        "",
        "msg/s: 1e6 / (encode + decode medians), one core. pack/unpack: the baseline, plain",
        f"msgpack {res['msgpack']} of the same wire map (no conversion, no validation); "
        "ratio: ours / baseline,",
        "encode + decode medians.",
        f"{res['repeat']} timed calls per type and operation; {res['cpu_count']} CPUs, load "
        f"average {la[0]:.2f} {la[1]:.2f} {la[2]:.2f}",
        "(figures need an idle machine)",
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    if args.repeat < 10:
        raise SystemExit("--repeat: needs at least 10 timed calls")
    res = measure(args.repeat)
    print(json.dumps(res, indent=2) if args.json else table(res))
    return 0
