"""Human and JSON views of boxpush messages, for the command-line tools."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from protocol import messages as m
from protocol.schema import Record, specs

MAX_LIST = 16
PLUS_MINUS = "\u00b1"


def to_jsonable(value: Any, *, max_array: int = 1000) -> Any:
    """A message or record as plain JSON types; arrays larger than ``max_array`` items are
    summarised (dtype, shape, min, max) instead of listed."""
    if isinstance(value, Record):
        out = {f.name: to_jsonable(getattr(value, f.name), max_array=max_array)
               for f, _ in specs(type(value))}
        if isinstance(value, m.Message):
            out = {"schema": value.SCHEMA, "version": value.VERSION, **out}
        return out
    if isinstance(value, np.ndarray):
        if value.size <= max_array:
            return value.tolist()
        return {"dtype": value.dtype.str, "shape": list(value.shape),
                "min": float(value.min()), "max": float(value.max())}
    if isinstance(value, tuple):
        return [to_jsonable(v, max_array=max_array) for v in value]
    if isinstance(value, dict):
        return {k: to_jsonable(v, max_array=max_array) for k, v in value.items()}
    return value


def position_cells(p: m.PoseCov | m.Pose2D) -> str:
    return f"x={p.x:8.3f} y={p.y:8.3f} th={math.degrees(p.theta):7.1f}deg"


def pose_cells(p: m.PoseCov) -> str:
    P = p.covariance
    return (f"{position_cells(p)} "
            f"sd=({math.sqrt(max(P[0, 0], 0)):.3f},{math.sqrt(max(P[1, 1], 0)):.3f} m,"
            f"{math.degrees(math.sqrt(max(P[2, 2], 0))):.1f}deg)")


def pose_sigmas(P: np.ndarray) -> tuple[float, float]:
    """The 1-sigma spread of a pose covariance ``P`` (3x3 over x, y, theta): along the most
    uncertain direction of the position (m, the square root of the largest eigenvalue of the xy
    block) and of the heading (rad)."""
    P = np.asarray(P, float)
    w = np.linalg.eigvalsh(P[:2, :2])
    return math.sqrt(max(float(w[-1]), 0.0)), math.sqrt(max(float(P[2, 2]), 0.0))


def robot_pose_cells(msg: m.RobotPose) -> str:
    """A robot's pose, how it knows it (its localisation state) and its sigmas
    (:func:`pose_sigmas`) after a plus-minus sign: position in m, heading in degrees."""
    s_xy, s_th = pose_sigmas(msg.pose.covariance)
    return (f"{position_cells(msg.pose)} {msg.localisation:<14s} "
            f"{PLUS_MINUS}{s_xy:.3f} m {PLUS_MINUS}{math.degrees(s_th):.2f} deg")


def summary(msg: m.Message) -> str:
    """One line describing a message."""
    head = f"t={msg.stamp:9.2f} seq={msg.seq:<7d} {msg.source:<12s} {type(msg).__name__:<16s}"
    match msg:
        case m.RobotPose():
            body = f"{msg.robot_id:<6s} {robot_pose_cells(msg)}"
        case m.Scan():
            r = msg.ranges
            body = f"{msg.robot_id:<6s} {len(r)} beams, min {float(r.min()):.2f} m"
        case m.CameraFrame():
            body = f"{msg.robot_id:<6s} {msg.width}x{msg.height} {msg.encoding}"
        case m.Encoders():
            body = f"{msg.robot_id:<6s} ticks L={msg.left_ticks} R={msg.right_ticks}"
        case m.WheelCommand():
            body = f"{msg.robot_id:<6s} L={msg.left_m_s:+.3f} R={msg.right_m_s:+.3f} m/s"
        case m.BoxObservations():
            body = f"{msg.robot_id:<6s} " + "; ".join(
                f"{o.face or '?'} {pose_cells(o.pose)} n={o.n_points}" for o in msg.observations)
        case m.RobotStatus():
            body = f"{msg.robot_id:<6s} {msg.state} ok={msg.sensors_ok} " + " ".join(
                f"{k}={v}" for k, v in sorted(msg.counters.items()))
        case m.FusedBox():
            body = f"{msg.box_id:<6s} {msg.state:<9s} {pose_cells(msg.pose)} n={msg.n_observations}"
        case m.BoxMap():
            body = f"{len(msg.boxes)} boxes, robots alive: {','.join(msg.robots_alive) or '-'}"
        case m.Truth():
            body = f"{len(msg.robots)} robots, {len(msg.boxes)} boxes"
        case m.Teleport():
            p = msg.pose
            body = (f"{msg.robot_id:<6s} to x={p.x:.3f} y={p.y:.3f} th={p.theta:.3f} "
                    f"at {msg.at_s:.2f} s")
        case m.Clock():
            body = f"rtf target {msg.realtime_factor:g} measured {msg.measured_factor:.2f}"
        case m.Goal():
            t = msg.pose
            which = (msg.box_id or "box near ({:g}, {:g})".format(*msg.near)) if not msg.cancel \
                else "cancel"
            body = (f"{msg.goal_id:<8s} {which} -> x={t.x:.3f} y={t.y:.3f} "
                    f"th={math.degrees(t.theta):.1f} deg")
        case m.GoalStatus():
            body = (f"{msg.goal_id:<8s} {msg.state:<9s} box={msg.box_id or '-'} "
                    f"robots={','.join(msg.robots) or '-'} err={msg.error_m:.3f} m "
                    f"{msg.heading_error_deg:.1f} deg" + (f" ({msg.reason})" if msg.reason else ""))
        case m.Task():
            body = (f"{msg.robot_id:<6s} " + (f"{msg.goal_id} box={msg.box_id} slot {msg.slot} "
                    f"of {','.join(msg.team)} go={msg.go}" if msg.goal_id else "stand down"))
        case m.TaskProgress():
            body = (f"{msg.robot_id:<6s} {msg.phase:<10s} goal={msg.goal_id or '-'} "
                    f"box={msg.box_id or '-'}" + (f" ({msg.reason})" if msg.reason else ""))
        case _:
            body = ""
    return f"{head} {body}"


def map_table(bm: m.BoxMap) -> str:
    rows = [f"map at t={bm.stamp:.2f} s: {len(bm.boxes)} boxes; robots alive: "
            f"{', '.join(bm.robots_alive) or '-'}; gone: {', '.join(bm.robots_gone) or '-'}"]
    rows.append(f"{'box':<8s}{'state':<11s}{'x m':>9s}{'y m':>9s}{'th deg':>9s}{'sd_x':>8s}"
                f"{'sd_y':>8s}{'sd_th':>7s}{'obs':>6s}  robots / faces")
    for b in bm.boxes:
        P = b.pose.covariance
        rows.append(
            f"{b.box_id:<8s}{b.state:<11s}{b.pose.x:9.3f}{b.pose.y:9.3f}"
            f"{math.degrees(b.pose.theta):9.1f}{math.sqrt(max(P[0, 0], 0)):8.3f}"
            f"{math.sqrt(max(P[1, 1], 0)):8.3f}{math.degrees(math.sqrt(max(P[2, 2], 0))):7.1f}"
            f"{b.n_observations:6d}  {','.join(b.robots)} / {','.join(b.faces)}")
    return "\n".join(rows)
