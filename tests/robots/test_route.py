"""Shortest routes round boxes (robots/route.py): a visibility graph over grown corners."""

from __future__ import annotations

import numpy as np

from robots.box_path import Rect, rect_signed_distance
from robots.route import grown_corners, shortest_route

BOX = Rect((2.0, 0.0, 0.0), 1.0, 0.5)


def clear_of(rects, d):
    def free(pts):
        ok = np.ones(len(pts), bool)
        for o in rects:
            ok &= rect_signed_distance(pts, o.pose, o.length_m, o.width_m) >= d
        return ok
    return free


def test_grown_corners_of_a_turned_box():
    c = grown_corners(Rect((1.0, 2.0, np.pi / 2), 1.0, 0.5), 0.1)
    assert np.allclose(c, [[0.65, 2.6], [0.65, 1.4], [1.35, 1.4], [1.35, 2.6]])


def test_the_route_goes_round_the_box_by_its_nearer_corners():
    route = shortest_route((0.0, 0.1), (4.0, 0.1), [(BOX, 0.35)], clear_of([BOX], 0.3))
    assert np.allclose(route[-1], [4.0, 0.1]) and len(route) == 3
    assert np.allclose(route[0], [1.15, 0.6]) and np.allclose(route[1], [2.85, 0.6])
    free = shortest_route((0.0, 2.0), (4.0, 2.0), [(BOX, 0.35)], clear_of([BOX], 0.3))
    assert len(free) == 1  # nothing in the way: straight there


def test_no_route_when_the_goal_is_walled_in():
    walls = [Rect((4.0, y, 0.0), 2.0, 0.2) for y in (1.0, -1.0)] + \
        [Rect((x, 0.0, 0.0), 0.2, 2.2) for x in (3.0, 5.0)]
    assert shortest_route((0.0, 0.0), (4.0, 0.0), [(w, 0.3) for w in walls],
                          clear_of(walls, 0.25)) is None
