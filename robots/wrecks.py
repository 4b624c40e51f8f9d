"""Where a robot that left the fleet may stand: its last published pose and on along its heading,
or where the laser sees its disc.

A robot that dies driving rolls on until its drive's command watchdog stops it (at up to 0.35 m/s
for the world's 0.5 s: ``roll_max_m``); one that was pushing a box rolls only until its disc meets
the box, and pushes it on. So the wreck's extent is its disc swept from the last pose along the
heading by the run that is free before the disc touches the box (as this robot sees the box),
at most ``roll_max_m``: flush with the face it was pushing, or the whole run in open floor.
A robot that died turning, or was pushed on by the box it pressed, stands where no last pose and
heading put it: :func:`sight` fits its disc (of the robot's known radius) to the scan's returns
within its reach, and a fit that is better than a straight line's says where it is.

Conventions: map frame (REP-103), SI units, radians; poses ``[x, y, theta]``; a box is
``(pose, length_m, width_m)``. Nothing here imports zenoh or the simulator.
"""

from __future__ import annotations

import math

import numpy as np

from .box_path import Rect, rect_signed_distance

ROLL_STEP_M = 0.01


def moved(a: Rect, b: Rect, by_m: float) -> bool:
    """Whether rectangle ``b`` stands more than ``by_m`` from ``a`` or is that much longer or
    shorter (a wreck placed again)."""
    return (abs(a.length_m - b.length_m) > by_m
            or math.hypot(a.pose[0] - b.pose[0], a.pose[1] - b.pose[1]) > by_m)


def free_run(last, box_pose, box_length_m: float, box_width_m: float, radius_m: float,
             roll_max_m: float) -> float:
    """How far a disc of ``radius_m`` at ``last`` may have rolled along its heading, at most
    ``roll_max_m``, before touching the box (0 when it touches it already)."""
    s = np.arange(0.0, roll_max_m + 0.5 * ROLL_STEP_M, ROLL_STEP_M)
    c, si = math.cos(last[2]), math.sin(last[2])
    centres = np.column_stack([last[0] + s * c, last[1] + s * si])
    clear = rect_signed_distance(centres, box_pose, box_length_m, box_width_m) >= radius_m
    if clear.all():
        return float(s[-1])
    first = int(np.argmin(clear))  # the first centre whose disc meets the box
    return float(s[first - 1]) if first > 0 else 0.0


def wreck_rect(last, box_pose, box_length_m: float, box_width_m: float, radius_m: float,
               roll_max_m: float) -> Rect:
    """The rectangle round the disc swept from ``last`` over its :func:`free_run`: ``2 r``
    wide, ``2 r`` plus the run long, along the wreck's heading."""
    run = free_run(last, box_pose, box_length_m, box_width_m, radius_m, roll_max_m)
    c, s = math.cos(last[2]), math.sin(last[2])
    centre = (float(last[0] + 0.5 * run * c), float(last[1] + 0.5 * run * s), float(last[2]))
    return Rect(centre, 2.0 * radius_m + run, 2.0 * radius_m)


def wreck_centres(last, roll_max_m: float, step_m: float = 0.1) -> list[tuple[float, float]]:
    """Points every ``step_m`` from ``last`` on along its heading to ``roll_max_m``: where
    the wreck's centre may be, whatever the box did."""
    out = []
    for k in range(int(round(roll_max_m / step_m)) + 1):
        d = step_m * k
        out.append((last[0] + d * math.cos(last[2]), last[1] + d * math.sin(last[2])))
    return out


def fit_disc(points, radius_m: float, seed_xy, iterations: int = 10):
    """The centre of a disc of known ``radius_m`` through ``points`` (N, 2): Gauss-Newton on
    the radial residuals from ``seed_xy``; ``(centre, rms)`` or None if it does not converge."""
    pts = np.asarray(points, float)
    c = np.asarray(seed_xy, float).copy()
    for _ in range(iterations):
        d = pts - c
        rho = np.hypot(d[:, 0], d[:, 1])
        if (rho < 1e-9).any():
            return None
        res = rho - radius_m
        J = -d / rho[:, None]  # d(res)/d(c)
        try:
            step = np.linalg.lstsq(J, -res, rcond=None)[0]
        except np.linalg.LinAlgError:
            return None
        c = c + step
        if np.hypot(*step) < 1e-5:
            break
    res = np.hypot(*(pts - c).T) - radius_m
    return c, float(np.sqrt(np.mean(res ** 2)))


def _line_rms(points) -> float:
    """The rms distance of ``points`` from their best straight line."""
    q = np.asarray(points, float) - np.mean(points, axis=0)
    return float(np.linalg.svd(q, compute_uv=False)[-1] / math.sqrt(len(q)))


def sight(points_map, laser_xy, last, roll_max_m: float, radius_m: float, sigma_r: float,
          min_points: int = 8):
    """Where the wreck last published at ``last`` stands, seen in ``points_map`` (the scan's
    returns in the map frame, those on the box, other boxes and other robots already taken
    out): the disc of ``radius_m`` fitted to the returns within its reach (``roll_max_m`` from
    the last pose, plus the radius and 5 cm), its centre (x, y) or None. A fit is taken when it
    uses ``min_points`` returns or more (after the ones off it by more than 3 sigma are
    dropped), fits them within 2.5 ``sigma_r`` rms, better than a straight line does by half
    (a stretch of wall or face is no robot), and its centre lies within reach."""
    pts = np.asarray(points_map, float).reshape(-1, 2)
    reach = roll_max_m + radius_m + 0.05
    near = pts[np.hypot(pts[:, 0] - last[0], pts[:, 1] - last[1]) <= reach]
    if len(near) < min_points:
        return None
    for _ in range(2):  # fit, drop the returns off the disc (a wall behind it), fit again
        mid = near.mean(axis=0)
        away = mid - np.asarray(laser_xy, float)
        seed = mid + 0.7 * radius_m * away / max(float(np.hypot(*away)), 1e-9)
        out = fit_disc(near, radius_m, seed)
        if out is None:
            return None
        c, rms = out
        keep = np.abs(np.hypot(*(near - c).T) - radius_m) <= 3.0 * sigma_r
        if keep.all():
            break
        near = near[keep]
        if len(near) < min_points:
            return None
    if (rms > 2.5 * sigma_r or rms > 0.5 * _line_rms(near)
            or math.hypot(c[0] - last[0], c[1] - last[1]) > roll_max_m + 0.05):
        return None
    return float(c[0]), float(c[1])
