"""``boxpush paper``: the 2008 paper's worked example (two laser points -> box pose), reproduced.

Two conventions are printed side by side:

* **the paper's**, as printed: millimetres and degrees; the scanner frame has angles 0..180 deg
  with 90 deg straight ahead, ``A = d1 (cos alpha, sin alpha)``; the relative pose is listed
  forward coordinate first, ``o' = [o_y, o_x, theta']`` with ``theta' = arctan(dy/dx)`` of AB in
  the scanner frame, and it is added to the robot heading as it stands (``T = T'' T'``);
* **REP-103** (the rest of boxpush): metres and radians, laser frame x forward, y left, bearing
  = scanner angle - 90 deg; the box heading is that of its long axis along AB, in
  ``(-pi/2, pi/2]`` (two points cannot tell the box's front from its back); the laser sits at
  the robot's base origin, and the box in map is ``compose(robot, relative)``.

The geometry is :func:`robots.two_point.two_point_pose` in both: the centre is the circle
intersection at the half diagonal from A and B, the solution farther from the scanner.

    boxpush paper --alpha 82 --beta 99.5 --d1 2435 --d2 2968 --robot 1000,1500,-18 [--json]
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from protocol.frames import compose, pose_to_matrix

from .two_point import two_point_pose


def _finite(name: str):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: expected a number, got {text!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{name}: must be finite, got {text!r}")
        return v
    return parse


def _positive(name: str):
    base = _finite(name)

    def parse(text: str) -> float:
        v = base(text)
        if v <= 0:
            raise argparse.ArgumentTypeError(f"{name}: must be > 0, got {text!r}")
        return v
    return parse


def _robot(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"--robot: expected x,y,theta (mm, mm, deg), got {text!r}")
    return tuple(_finite("--robot")(p) for p in parts)  # type: ignore[return-value]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--alpha", type=_finite("--alpha"), required=True,
                        help="scanner angle of point A, deg (0..180, 90 straight ahead)")
    parser.add_argument("--beta", type=_finite("--beta"), required=True,
                        help="scanner angle of point B, deg")
    parser.add_argument("--d1", type=_positive("--d1"), required=True, help="range to A, mm")
    parser.add_argument("--d2", type=_positive("--d2"), required=True, help="range to B, mm")
    parser.add_argument("--robot", type=_robot, required=True, metavar="X,Y,THETA",
                        help="robot pose by odometry: mm, mm, deg")
    parser.add_argument("--length", type=_positive("--length"), default=1000.0,
                        help="box length, mm (default 1000)")
    parser.add_argument("--width", type=_positive("--width"), default=500.0,
                        help="box width, mm (default 500)")
    parser.add_argument("--json", action="store_true", help="print a JSON document")


def reproduce(alpha_deg: float, beta_deg: float, d1_mm: float, d2_mm: float,
              robot_mm_deg, length_mm: float = 1000.0, width_mm: float = 500.0) -> dict:
    """Every number of the worked example, in the paper's convention and in REP-103."""
    a, b = math.radians(alpha_deg), math.radians(beta_deg)
    A = d1_mm * np.array([math.cos(a), math.sin(a)])
    B = d2_mm * np.array([math.cos(b), math.sin(b)])
    cx, cy, th = two_point_pose(A, B, length_mm, width_mm)
    relative = np.array([cy, cx, th])  # the paper lists the forward coordinate first
    rx, ry, rt = robot_mm_deg
    T2 = pose_to_matrix([rx, ry, math.radians(rt)])
    T1 = pose_to_matrix(relative)
    T = T2 @ T1
    glob = np.array([T[0, 2], T[1, 2], math.radians(rt) + th])

    # REP-103: bearing = scanner angle - 90 deg, metres, radians
    A_rep = d1_mm / 1000.0 * np.array([math.cos(a - math.pi / 2), math.sin(a - math.pi / 2)])
    B_rep = d2_mm / 1000.0 * np.array([math.cos(b - math.pi / 2), math.sin(b - math.pi / 2)])
    rel_rep = two_point_pose(A_rep, B_rep, length_mm / 1000.0, width_mm / 1000.0)
    robot_rep = np.array([rx / 1000.0, ry / 1000.0, math.radians(rt)])
    glob_rep = compose(robot_rep, rel_rep)

    def deg(p):
        return [float(p[0]), float(p[1]), math.degrees(float(p[2]))]

    return {
        "A": A.tolist(), "B": B.tolist(), "AB_length": float(np.hypot(*(B - A))),
        "relative": deg(relative), "global": deg(glob),
        "T_prime": T1.tolist(), "T_double_prime": T2.tolist(), "T": T.tolist(),
        "relative_rep103": [float(v) for v in rel_rep],
        "global_rep103": [float(v) for v in glob_rep],
        "robot_rep103": [float(v) for v in robot_rep],
        "units": {"paper": "mm, mm, deg", "rep103": "m, m, rad"},
    }


def _matrix(name: str, M) -> list[str]:
    rows = [f"  [{M[i][0]:9.4f} {M[i][1]:9.4f} {M[i][2]:10.1f}]" for i in range(3)]
    return [f"{name} ="] + rows


def _table(res: dict) -> str:
    r, g = res["relative"], res["global"]
    rr, gr = res["relative_rep103"], res["global_rep103"]
    lines = [
        "paper convention (mm, deg; o' forward coordinate first):",
        f"  A = ({res['A'][0]:.1f}, {res['A'][1]:.1f})  B = ({res['B'][0]:.1f}, {res['B'][1]:.1f})"
        f"  |AB| = {res['AB_length']:.0f}",
        f"  relative o' = [{r[0]:.0f}, {r[1]:.0f}, {r[2]:.1f} deg]",
        f"  global      = [{g[0]:.0f}, {g[1]:.0f}, {g[2]:.1f} deg]",
        *_matrix("T'", res["T_prime"]), *_matrix("T''", res["T_double_prime"]),
        *_matrix("T = T'' T'", res["T"]),
        "REP-103 (m, rad; laser at the base origin; heading of the long axis, modulo pi):",
        f"  relative = [{rr[0]:.4f}, {rr[1]:.4f}, {rr[2]:.4f}]  ({math.degrees(rr[2]):.1f} deg)",
        f"  global   = [{gr[0]:.4f}, {gr[1]:.4f}, {gr[2]:.4f}]  ({math.degrees(gr[2]):.1f} deg)",
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    res = reproduce(args.alpha, args.beta, args.d1, args.d2, args.robot, args.length, args.width)
    print(json.dumps(res, indent=2) if args.json else _table(res))
    return 0
