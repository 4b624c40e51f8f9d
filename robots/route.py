"""Shortest routes for a robot's centre round rectangles (boxes): a visibility graph.

The nodes are the start, the goal and the corners of each rectangle grown by a margin (a robot
at a grown corner clears the box by that much); an edge joins two nodes when every point along
it, each ``step_m``, passes the caller's ``free`` test (off the walls, clear of every box: the
caller knows what is in the way). Dijkstra over that graph gives the route. Used by the pusher
to reach its contact point (robots/pusher.py) and by a look to reach its viewpoints
(robots/look.py).

Conventions: map frame, metres. Pure: no clock, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from .box_path import Rect, rect_signed_distance


def clear_of(pts: np.ndarray, rects, clear_m: float, walls, robot_radius_m: float) -> np.ndarray:
    """Which robot centres ``pts`` (N, 2) keep ``clear_m`` from every rectangle of ``rects``
    and the robot's radius (plus 3 cm, and half a cell's diagonal) from the walls of the
    signed distance field ``walls`` (robots/box_path.py; None: no walls)."""
    ok = np.ones(len(pts), bool)
    for o in rects:
        ok &= rect_signed_distance(pts, o.pose, o.length_m, o.width_m) >= clear_m - 1e-6
    if walls is not None and ok.any():
        ok &= walls.lookup(pts) >= robot_radius_m + 0.03 + walls.cell * math.sqrt(0.5)
    return ok


def grown_corners(rect: Rect, grow_m: float) -> np.ndarray:
    """The four corners (4, 2) of ``rect`` grown by ``grow_m`` on every side."""
    c, s = math.cos(rect.pose[2]), math.sin(rect.pose[2])
    hx, hy = 0.5 * rect.length_m + grow_m, 0.5 * rect.width_m + grow_m
    return np.array([[rect.pose[0] + c * x - s * y, rect.pose[1] + s * x + c * y]
                     for x, y in ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy))])


def shortest_route(start, goal, rings: Sequence[tuple[Rect, float]],
                   free: Callable[[np.ndarray], np.ndarray],
                   step_m: float = 0.05) -> list[np.ndarray] | None:
    """The shortest route from ``start`` to ``goal`` (map ``(x, y)``) through the free corners
    of each ``(rect, grow_m)`` of ``rings`` grown by ``grow_m``, every edge ``free`` at each
    ``step_m``: its points after ``start``, the last being ``goal``; None when there is none.
    ``free(pts)`` takes (N, 2) points and returns (N,) booleans."""
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    nodes = [start, goal]
    for rect, grow in rings:
        for q in grown_corners(rect, grow):
            if free(q[None, :]).all():
                nodes.append(q)

    def ok(a, b) -> bool:
        k = max(3, int(np.linalg.norm(b - a) / step_m) + 1)
        u = np.linspace(0.0, 1.0, k)[1:-1, None]
        return bool(free(a + u * (b - a)).all())

    n = len(nodes)
    dist = [math.inf] * n
    prev = [-1] * n
    dist[0] = 0.0
    done = [False] * n
    for _ in range(n):
        i = min((j for j in range(n) if not done[j]), key=lambda j: dist[j], default=None)
        if i is None or dist[i] == math.inf or i == 1:
            break
        done[i] = True
        for j in range(n):
            if not done[j]:
                d = dist[i] + float(np.linalg.norm(nodes[j] - nodes[i]))
                if d < dist[j] and ok(nodes[i], nodes[j]):
                    dist[j], prev[j] = d, i
    if dist[1] == math.inf:
        return None
    out, i = [], 1
    while i > 0:
        out.append(nodes[i])
        i = prev[i]
    return out[::-1]
