"""Where a robot that left the fleet may stand: its last published pose, and on along its heading.

A robot that dies driving rolls on until its drive's command watchdog stops it (at up to 0.35 m/s
for the world's 0.5 s: ``roll_max_m``); one that was pushing a box rolls only until its disc meets
the box, and pushes it on. So the wreck's extent is its disc swept from the last pose along the
heading by the run that is free before the disc touches the box (as this robot sees the box),
at most ``roll_max_m``: flush with the face it was pushing, or the whole run in open floor.

Conventions: map frame (REP-103), SI units, radians; poses ``[x, y, theta]``; a box is
``(pose, length_m, width_m)``. Nothing here imports zenoh or the simulator.
"""

from __future__ import annotations

import math

import numpy as np

from .box_path import Rect, rect_signed_distance

ROLL_STEP_M = 0.01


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
