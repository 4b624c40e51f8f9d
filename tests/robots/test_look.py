"""A look round a place for a box the map lacks (robots/look.py): where it stands to look, the
order it goes round, the hand-over to the behaviour, and what it does when kept from a
viewpoint. Closed-form geometry and a kinematic robot; no simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robots.behaviour import Command
from robots.box_path import Rect, rect_signed_distance
from robots.config import Outline
from robots.floor_plan import FloorPlan
from robots.look import FACE, SEARCH, Look, LookParams, viewpoints

ROOM = (Outline(points=((0.0, 0.0), (10.0, 0.0), (10.0, 8.0), (0.0, 8.0))),
        Outline(points=((6.6, 4.6), (7.4, 4.6), (7.4, 5.4), (6.6, 5.4))))  # a pillar
R = 0.2


@pytest.fixture(scope="module")
def plan():
    return FloorPlan.from_outlines(ROOM)


def ring(place, ring_m=1.3, n=8):
    a = 2.0 * math.pi * np.arange(n) / n
    return np.asarray(place) + ring_m * np.column_stack([np.cos(a), np.sin(a)])


def test_the_viewpoints_keep_off_walls_boxes_and_out_of_sight_of_the_place(plan):
    assert np.allclose(viewpoints((3.0, 3.0), 1.3, 8, R, 0.15, plan), ring((3.0, 3.0)))
    # by the west wall: the three viewpoints beyond or within 0.35 m of it are left out
    near_wall = viewpoints((1.0, 4.0), 1.3, 8, R, 0.15, plan)
    assert np.allclose(near_wall, ring((1.0, 4.0))[[0, 1, 2, 6, 7]])
    # a box standing on the east viewpoint
    boxed = viewpoints((3.0, 3.0), 1.3, 8, R, 0.15, plan, [Rect((4.4, 3.0, 0.0), 0.5, 0.3)])
    assert np.allclose(boxed, ring((3.0, 3.0))[1:])
    # the east viewpoint inside the pillar (6.6-7.4 x 4.6-5.4)
    pillar = viewpoints((5.9, 5.0), 1.3, 8, R, 0.15, plan)
    assert np.allclose(pillar, ring((5.9, 5.0))[1:])
    # a partition (x 3.6-3.7, y 2-4) between the place and its three eastern viewpoints, which
    # stand clear of it (the east one 0.6 m off): out of sight of the place
    screen = FloorPlan.from_outlines(ROOM + (Outline(points=((3.6, 2.0), (3.7, 2.0), (3.7, 4.0),
                                                             (3.6, 4.0))),))
    assert np.allclose(viewpoints((3.0, 3.0), 1.3, 8, R, 0.15, screen), ring((3.0, 3.0))[2:7])
    assert len(viewpoints((0.3, 0.3), 1.3, 8, R, 0.15, plan)) == 1  # a corner: one left


def drive(look, pose, t, dt=0.05, until=None, measuring=lambda t: False, steps=4000):
    """A kinematic robot following the look's commands; the behaviour (when the look hands
    over) turns on the spot as its search does. Returns the pose, the time and the commands'
    record ``(t, stage, handed_over)``."""
    log = []
    pose = np.asarray(pose, float)
    for _ in range(steps):
        cmd = look.step(t, pose, None, measuring(t))
        log.append((t, look.stage, cmd is None))
        if until is not None and until(look, t):
            break
        c = Command(0.0, -0.6) if cmd is None else cmd
        pose = pose + dt * np.array([c.v_m_s * math.cos(pose[2]), c.v_m_s * math.sin(pose[2]),
                                     c.omega_rad_s])
        t += dt
    return pose, t, log


def test_a_look_goes_to_the_nearest_viewpoint_faces_the_place_and_hands_over(plan):
    look = Look(LookParams(), R, plan)
    assert look.start((3.0, 3.0), (), (6.0, 3.5, math.pi), now=0.0) == ""
    assert np.allclose(look.target, [4.3, 3.0])  # the east one: nearest the robot
    pose, t, log = drive(look, (6.0, 3.5, math.pi), 0.0, until=lambda lk, t: lk.searches == 1)
    assert np.hypot(*(pose[:2] - [4.3, 3.0])) <= LookParams().arrive_m
    heading_to_place = math.atan2(3.0 - pose[1], 3.0 - pose[0])
    assert abs(math.remainder(pose[2] - heading_to_place, 2 * math.pi)) <= math.radians(10.0)
    assert log[-1][1:] == (SEARCH, True) and t < 15.0
    # the behaviour has the wheels for search_s, then the look goes on round the ring
    start = t
    pose, t, log = drive(look, pose, t, until=lambda lk, t: lk.stage != SEARCH)
    assert t - start == pytest.approx(LookParams().search_s, abs=0.06)
    assert all(handed for _, stage, handed in log[:-1])
    assert np.allclose(look.target, ring((3.0, 3.0))[1])  # counter-clockwise: the next one


def test_without_a_pose_at_the_start_the_ring_begins_nearest_the_first_step(plan):
    look = Look(LookParams(), R, plan)
    look.start((3.0, 3.0), ())
    look.step(0.0, (3.0, 1.2, 0.0))
    assert np.allclose(look.target, [3.0, 1.7])  # the south one


def test_a_look_goes_round_a_box_in_its_way():
    # Just done with a box (b06 of the dense world), the robot stands 0.27 m off its face; the
    # straight line to the nearest viewpoint runs through that box.
    box = Rect((11.0, 6.1, 0.0), 1.0, 0.5)
    look = Look(LookParams(), R, None)
    start = (10.95, 5.33, 2.17)
    look.start((8.5, 8.5), [box], start)
    target = look.target.copy()
    assert target[0] > 9.0 and target[1] < 8.5  # the south-east one
    a, b = np.asarray(start[:2]), target
    u = np.linspace(0.0, 1.0, 50)[:, None]
    assert (rect_signed_distance(a + u * (b - a), box.pose, 1.0, 0.5) < 0.0).any()
    track = []
    pose = np.asarray(start, float)
    t = 0.0
    while look.searches == 0 and t < 60.0:
        cmd = look.step(t, pose, None) or Command(0.0, 0.0)
        pose = pose + 0.05 * np.array([cmd.v_m_s * math.cos(pose[2]),
                                       cmd.v_m_s * math.sin(pose[2]), cmd.omega_rad_s])
        track.append(pose[:2].copy())
        t += 0.05
    assert look.searches == 1 and np.hypot(*(pose[:2] - target)) <= LookParams().arrive_m
    clearance = rect_signed_distance(np.array(track), box.pose, 1.0, 0.5)
    assert clearance.min() >= R + 0.05, clearance.min()


def test_a_look_waits_while_the_behaviour_measures_a_label(plan):
    look = Look(LookParams(), R, plan)
    look.start((3.0, 3.0), (), (4.3, 3.0, math.pi), now=0.0)
    pose, t, _ = drive(look, (4.3, 3.0, math.pi), 0.0, until=lambda lk, t: lk.searches == 1)
    start = t
    busy = lambda s: start + 10.0 <= s <= start + 20.0  # noqa: E731  centring, fitting
    _, t, _ = drive(look, pose, t, until=lambda lk, s: lk.stage != SEARCH, measuring=busy)
    assert t == pytest.approx(start + 20.0, abs=0.06)


def test_kept_from_a_viewpoint_the_look_goes_on_to_the_next(plan):
    p = LookParams()
    look = Look(p, R, plan)
    look.start((3.0, 3.0), (), (4.3, 2.0, math.pi / 2), now=0.0)
    first = look.target.copy()
    wall = np.array([[0.3, 0.0]])  # something 0.3 m ahead, always: it never drives
    t = 0.0
    while np.allclose(look.target, first) and t < 60.0:
        cmd = look.step(t, (4.3, 2.0, math.atan2(first[1] - 2.0, first[0] - 4.3)), wall)
        assert cmd.v_m_s == 0.0
        t += 0.1
    dist = float(np.hypot(*(first - [4.3, 2.0])))  # nothing known in the way: straight there
    assert t == pytest.approx(p.blocked_s + dist / p.speed_m_s, abs=0.15)
    assert look.visited == 1 and look.stage != FACE


def test_a_place_with_nowhere_to_look_from_is_refused(plan):
    look = Look(LookParams(), R, plan)
    why = look.start((7.0, 5.0), [Rect((7.0, 5.0, 0.0), 3.6, 3.6)], (2.0, 2.0, 0.0))
    assert why == "no place to look from within 1.3 m of (7, 5)"
    assert look.step(0.0, (2.0, 2.0, 0.0)) == Command(0.0, 0.0)


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="ring_m"):
        LookParams(ring_m=0.0)
    with pytest.raises(ValueError, match="search_s"):
        LookParams(search_s=math.nan)
