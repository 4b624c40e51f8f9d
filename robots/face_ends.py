"""One visible face: the box's position along it rests on the face's two ends.

Conventions as in robots/box_model.py: the laser frame (REP-103), box poses ``[x, y, theta]``
(m, m, rad), faces 0: +x, 1: +y, 2: -x, 3: -y; bearings in radians counter-clockwise from laser x.

With one visible face the ranges say nothing about the position along the face. Each corner's
bearing is then known to lie between the last beam on the face and the next one (uniform over
the gap: variance ``gap^2/12``; a hidden end, anywhere the face length allows): two
pseudo-measurements of the corners' bearings that join the range beams in the Gauss-Newton fit
(robots/laser_box.py).

Usage::

    ends = end_bearings(pose, face, (j_lo, j_hi), view, shape)
    rows = corner_rows(pose, face, ends, shape, ascending=True)

Nothing here imports zenoh.
"""

from __future__ import annotations

import math

import numpy as np

from .box_model import HALF_PI, BoxShape, perp
from .scan_outline import ScanView


def end_bearings(pose, face: int, span: tuple[int, int], view: ScanView, shape: BoxShape):
    """Where face ``face``'s two corners lie in bearing, given its beams ``span = (j_lo, j_hi)``
    (the first and the last beam on it, inclusive): ``[(z, var)]`` for the lower-index and the
    higher-index end. A seen end lies between its last beam on the face and the next beam
    (uniform over the gap); a hidden end (the next beam hits something in front) anywhere
    beyond, up to the face length the visible points leave over."""
    ranges, angles, sigma_r = view.ranges, view.angles, view.sigma_r
    j_lo, j_hi = span
    x, y, t = pose
    phi = t + HALF_PI * face
    n = np.array([math.cos(phi), math.sin(phi)])
    b = n[0] * x + n[1] * y + shape.depths_m[face]
    dist = -b  # distance of the face's line from the scanner
    span_m = abs(angles[j_hi] - angles[j_lo]) * dist  # visible extent, roughly
    gap = abs(angles[1] - angles[0])
    out = []
    for side, j, j_out in ((-1, j_lo, j_lo - 1), (1, j_hi, j_hi + 1)):
        seen = False
        if 0 <= j_out < len(ranges):
            u = np.array([math.cos(angles[j_out]), math.sin(angles[j_out])])
            a = n @ u
            line_r = b / a if a < -1e-9 else math.inf
            seen = not (np.isfinite(ranges[j_out]) and ranges[j_out] < line_r - 3.0 * sigma_r)
        if seen:
            z, var = 0.5 * (angles[j] + angles[j_out]), gap * gap / 12.0
        else:
            slack = max(2.0 * shape.half_lengths_m[face] - span_m, gap * dist) / dist
            outward = side * math.copysign(1.0, angles[-1] - angles[0])
            z, var = angles[j] + 0.5 * outward * slack, slack * slack / 12.0
        out.append((float(z), float(var)))
    return out


def corner_rows(pose, face: int, ends, shape: BoxShape, ascending: bool = True):
    """Pseudo-measurement rows ``(z, var, predicted, gradient)`` for face ``face``'s corner
    bearings ``ends`` (from :func:`end_bearings`); ``ascending`` whether the beam angles grow
    with the beam index."""
    x, y, t = pose
    phi = t + HALF_PI * face
    n = np.array([math.cos(phi), math.sin(phi)])
    e = perp(n)
    offs = [shape.depths_m[face] * n + s * shape.half_lengths_m[face] * e for s in (-1.0, 1.0)]
    corners = [np.array([x, y]) + o for o in offs]
    bear = [math.atan2(c[1], c[0]) for c in corners]
    order = np.argsort(bear)  # the lower-index end is the corner at the lower bearing
    if not ascending:
        order = order[::-1]
    rows = []
    for (z, var), k in zip(ends, order):
        c, o = corners[k], offs[k]
        g_xy = np.array([-c[1], c[0]]) / (c @ c)
        rows.append((z, var, bear[k], np.array([g_xy[0], g_xy[1], g_xy @ perp(o)])))
    return rows
