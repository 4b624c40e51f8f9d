"""The fleet's map picture (fleet/render.py): each robot's last pose as a heading tick and its
95 % position ellipse, in the colour of its localisation state."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from fleet import render
from fleet.render import (CHI2_2_95, LOCALISATION_COLOURS, MIN_ELLIPSE_PX, PX_PER_M, MapView,
                          draw_map, ellipse_axes, render_map_png)
from protocol import messages as m
from world_sim import scenario

X, Y = 5.0, 4.0  # open floor of the default world


@pytest.fixture(scope="module")
def world():
    return scenario.load(scenario.DEFAULT_SCENARIO)


def covariance(s_major, s_minor, angle, s_th=0.01):
    c, s = math.cos(angle), math.sin(angle)
    R = np.array([[c, -s], [s, c]])
    P = np.eye(3) * s_th ** 2
    P[:2, :2] = R @ np.diag([s_major ** 2, s_minor ** 2]) @ R.T
    return P


def robot_pose(P, state="tracking", theta=math.radians(165)):
    return m.RobotPose(stamp=1.0, seq=0, source="r1", robot_id="r1", localisation=state,
                       pose=m.PoseCov.from_arrays([X, Y, theta], P))


def centre_px(world):
    return render.Canvas(world, PX_PER_M, render.MARGIN_PX).pt(X, Y)


def has_colour(img, u, v, colour, reach=2, tol=40):
    """Some pixel within ``reach`` of ``(u, v)`` is within ``tol`` of ``colour`` per channel."""
    patch = img[v - reach:v + reach + 1, u - reach:u + reach + 1].astype(int)
    return bool((np.abs(patch - np.array(colour)).max(axis=2) <= tol).any())


def at(centre, r_px, angle):
    """The pixel ``r_px`` from ``centre`` in map direction ``angle`` (image v points down)."""
    return (int(round(centre[0] + r_px * math.cos(angle))),
            int(round(centre[1] - r_px * math.sin(angle))))


def test_ellipse_axes_of_a_rotated_covariance():
    axes, angle = ellipse_axes(covariance(0.2, 0.1, math.radians(30))[:2, :2], CHI2_2_95)
    assert axes == pytest.approx([0.2 * math.sqrt(CHI2_2_95), 0.1 * math.sqrt(CHI2_2_95)])
    assert math.tan(angle) == pytest.approx(math.tan(math.radians(30)))  # up to the sign


def test_every_localisation_state_has_a_colour():
    assert set(LOCALISATION_COLOURS) == set(m.LOCALISATION_STATES)
    assert not set(LOCALISATION_COLOURS.values()) & set(render.PATH_COLOURS)


def test_the_95_percent_ellipse_is_drawn_at_its_radius_in_the_state_colour(world):
    a = math.radians(30)
    img = draw_map(world, MapView(None, None, {}, {}, {"r1": robot_pose(covariance(0.2, 0.1, a))}))
    green = LOCALISATION_COLOURS["tracking"]
    c = centre_px(world)
    major, minor = (s * math.sqrt(CHI2_2_95) * PX_PER_M for s in (0.2, 0.1))  # 29.4, 14.7 px
    for r, d in [(major, a), (major, a + math.pi), (minor, a + math.pi / 2),
                 (minor, a - math.pi / 2)]:
        assert has_colour(img, *at(c, r, d), green), (r, math.degrees(d))
        assert not has_colour(img, *at(c, 0.6 * r, d), green, reach=1), (r, math.degrees(d))
        assert not has_colour(img, *at(c, 1.3 * r, d), green, reach=1), (r, math.degrees(d))
    # the heading tick, 0.35 m along theta = 165 deg
    assert has_colour(img, *at(c, 0.3 * PX_PER_M, math.radians(165)), green)


def test_a_tight_ellipse_is_still_visible(world):
    pose = robot_pose(np.eye(3) * 1e-10, "lost")
    img = draw_map(world, MapView(None, None, {}, {}, {"r1": pose}))
    c = centre_px(world)
    red = LOCALISATION_COLOURS["lost"]
    assert has_colour(img, *at(c, MIN_ELLIPSE_PX, 0.0), red, reach=1)
    assert has_colour(img, *at(c, MIN_ELLIPSE_PX, math.pi / 2), red, reach=1)


def test_the_fleet_picture_draws_each_robots_last_published_pose(world, observer, tmp_path):
    P = covariance(0.1, 0.1, 0.0)
    observer._on_pose(robot_pose(P, "ambiguous").replace(stamp=1.0), "")
    far = robot_pose(P, "relocalising").replace(stamp=0.5)  # older: not the last pose
    observer._on_pose(far.replace(pose=m.PoseCov.from_arrays([1.0, 1.0, 0.0], P)), "")
    png = tmp_path / "map.png"
    render_map_png(str(png), world, observer)
    img = cv2.imread(str(png))
    r = 0.1 * math.sqrt(CHI2_2_95) * PX_PER_M
    assert has_colour(img, *at(centre_px(world), r, 0.0), LOCALISATION_COLOURS["ambiguous"])
    u, v = render.Canvas(world, PX_PER_M, render.MARGIN_PX).pt(1.0, 1.0)
    assert not has_colour(img, u + int(r), v, LOCALISATION_COLOURS["ambiguous"], reach=3)


def test_goals_are_drawn_at_their_targets_green_once_delivered_with_their_boxes_trails():
    sc = scenario.load(scenario.DEFAULT_SCENARIO.parent / "push.toml")
    g1, g2 = sc.goals[:2]
    trail = [(3.0 + 0.1 * k, 2.0, 0.0) for k in range(20)]
    view = MapView(None, None, {}, {}, {}, goals=((g1.goal_id, g1.box_id, g1.pose, True),
                                                  (g2.goal_id, g2.box_id, g2.pose, False)),
                   box_trails={g1.box_id: trail})
    img = draw_map(sc, view)
    cv = render.Canvas(sc, PX_PER_M, render.MARGIN_PX)
    # The first dash of each target's first side, from its first corner.
    from world_sim.scene import box_corners
    for g, colour in ((g1, render.GOAL_DONE), (g2, render.GOAL_OPEN)):
        c = np.asarray(box_corners(g.pose, 1.0, 0.5))
        u, v = cv.pt(*(c[0] + 0.05 * (c[1] - c[0])))
        assert has_colour(img, u, v, colour, reach=2), g.goal_id
    u, v = cv.pt(3.4, 2.0)
    assert has_colour(img, u, v, render.TRAIL, reach=2)
