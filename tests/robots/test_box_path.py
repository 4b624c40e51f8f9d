"""The box path planner: closed-form checks of the paths it returns, and its refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleet.robot_config import floor_plan
from robots.box_path import (ROTATE, TRANSLATE, BoxPath, BoxPlanner, PathParams, Rect, Refusal,
                             push_angle, team_offsets)
from robots.config import Outline
from robots.floor_plan import FloorPlan
from world_sim import scenario

L, W, R = 1.0, 0.5, 0.2
# Searches bounded by their expansion count only, not by the wall clock (a loaded machine must
# not change a result).
PARAMS = PathParams()


def wrap(a):
    return math.remainder(a, 2 * math.pi)


@pytest.fixture(scope="module")
def default_planner():
    sc = scenario.load(scenario.DEFAULT_SCENARIO)
    return BoxPlanner(FloorPlan.from_outlines(floor_plan(sc)), R, PARAMS)


@pytest.fixture(scope="module")
def dense():
    sc = scenario.load(scenario.DENSE_SCENARIO)
    fp = FloorPlan.from_outlines(floor_plan(sc))
    return sc, fp, BoxPlanner(fp, R, PARAMS)


def corners(pose, length=L, width=W):
    x, y, t = pose
    c, s = math.cos(t), math.sin(t)
    return np.array([[x + c * u - s * v, y + s * u + c * v]
                     for u, v in ((length / 2, width / 2), (-length / 2, width / 2),
                                  (-length / 2, -width / 2), (length / 2, -width / 2))])


def seg_seg(p1, p2, q1, q2) -> float:
    """Exact distance between two segments."""
    def pt_seg(p, a, b):
        d = b - a
        u = np.clip((p - a) @ d / (d @ d), 0.0, 1.0)
        return float(np.linalg.norm(p - (a + u * d)))

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    if (cross(q1, q2, p1) * cross(q1, q2, p2) < 0) and (cross(p1, p2, q1) * cross(p1, p2, q2) < 0):
        return 0.0
    return min(pt_seg(p1, q1, q2), pt_seg(p2, q1, q2), pt_seg(q1, p1, p2), pt_seg(q2, p1, p2))


def poly_gap(a: np.ndarray, b: np.ndarray) -> float:
    """Distance between the outlines of two convex polygons (0 if they cross or nest)."""
    def inside(p, poly):
        s = [np.sign((poly[(i + 1) % 4] - poly[i])[0] * (p - poly[i])[1]
                     - (poly[(i + 1) % 4] - poly[i])[1] * (p - poly[i])[0]) for i in range(4)]
        return all(v >= 0 for v in s) or all(v <= 0 for v in s)

    if inside(a[0], b) or inside(b[0], a):
        return 0.0
    return min(seg_seg(a[i], a[(i + 1) % 4], b[j], b[(j + 1) % 4])
               for i in range(4) for j in range(4))


def wall_gap(fp: FloorPlan, quad: np.ndarray) -> float:
    """Distance from the box outline to the floor plan's walls (0 if crossing)."""
    return min(seg_seg(quad[i], quad[(i + 1) % 4], fp.a[k], fp.b[k])
               for i in range(4) for k in range(len(fp)))


def dense_poses(path: BoxPath, step_m=0.02, step_rad=math.radians(2)):
    out = []
    w = path.waypoints
    for i, kind in enumerate(path.kinds):
        a, b = w[i], w[i + 1]
        if kind == TRANSLATE:
            n = max(2, int(np.linalg.norm(b[:2] - a[:2]) / step_m) + 1)
            for u in np.linspace(0, 1, n):
                out.append((a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1]), a[2]))
        else:
            d = wrap(b[2] - a[2])
            n = max(2, int(abs(d) / step_rad) + 1)
            for u in np.linspace(0, 1, n):
                out.append((a[0], a[1], a[2] + u * d))
    return out


def check_motion_model(path: BoxPath, params: PathParams, team_size=1):
    """Every translation keeps the heading and moves inside its face's cone; every rotation
    stays in place and is pushed on a long face; the ends are the start and the goal."""
    w = path.waypoints
    assert len(path.faces) == len(path.kinds) == len(w) - 1
    for i, (face, kind) in enumerate(zip(path.faces, path.kinds)):
        a, b = w[i], w[i + 1]
        if kind == TRANSLATE:  # (a turn below min_turn_rad is left to the translation)
            assert abs(wrap(b[2] - a[2])) <= params.min_turn_rad + 1e-9
            d = b[:2] - a[:2]
            assert np.linalg.norm(d) > 0
            off = wrap(math.atan2(d[1], d[0]) - (a[2] + push_angle(face)))
            assert abs(off) <= params.crab_rad + 1e-9, (i, math.degrees(off))
            if team_size > 1:
                assert face in (1, 3)
        else:
            assert kind == ROTATE
            assert np.allclose(a[:2], b[:2])
            assert face in (1, 3)
            assert abs(wrap(b[2] - a[2])) < math.pi


def test_straight_along_the_box_axis_in_open_floor():
    path = BoxPlanner(None, R, PARAMS).plan((0, 0, 0), (3, 0, 0), L, W)
    assert isinstance(path, BoxPath)
    assert path.kinds == (TRANSLATE,) and path.faces == (2,)  # pushed from behind (-x)
    assert path.length_m == pytest.approx(3.0)
    assert path.rotation_rad == 0.0 and path.repositions == 0


def test_sideways_goal_is_pushed_on_a_long_face():
    path = BoxPlanner(None, R, PARAMS).plan((0, 0, 0), (0, 2, 0), L, W)
    assert path.kinds == (TRANSLATE,) and path.faces == (3,)  # -y face pushes towards +y


def test_a_heading_change_is_a_turn_in_place_on_a_long_face():
    params = PathParams()
    path = BoxPlanner(None, R, params).plan((0, 0, 0), (0, 0, math.radians(60)), L, W)
    assert path.kinds == (ROTATE,) and path.faces[0] in (1, 3)
    assert path.rotation_rad == pytest.approx(math.radians(60))
    assert path.length_m == 0.0


@pytest.mark.parametrize("goal", [(6.0, 2.0, 0.0), (5.0, 4.0, math.pi / 2),
                                  (3.0, 4.5, -math.pi / 2), (5.5, 3.5, 0.5),
                                  (1.2, 3.8, 1.2), (5.5, 1.0, -0.8)])
def test_default_world_paths_keep_clearance_and_the_motion_model(default_planner, goal):
    sc = scenario.load(scenario.DEFAULT_SCENARIO)
    others = [Rect(tuple(b.pose), b.length_m, b.width_m) for b in sc.boxes if b.box_id != "b1"]
    path = default_planner.plan((3.0, 2.0, 0.0), goal, L, W, others)
    assert isinstance(path, BoxPath), path
    params = default_planner.params
    check_motion_model(path, params)
    assert np.allclose(path.waypoints[0], (3.0, 2.0, 0.0))
    assert np.allclose(path.waypoints[-1][:2], goal[:2])
    assert abs(wrap(path.waypoints[-1][2] - goal[2])) < 1e-9
    fp = default_planner.floor
    for pose in dense_poses(path):
        quad = corners(pose)
        assert wall_gap(fp, quad) >= params.box_clearance_m
        for o in others:
            assert poly_gap(quad, corners(o.pose, o.length_m, o.width_m)) >= params.box_clearance_m


def test_dense_world_path_around_the_pillar_keeps_clearance(dense):
    sc, fp, planner = dense
    others = [Rect(tuple(b.pose), b.length_m, b.width_m) for b in sc.boxes if b.box_id != "b01"]
    # b01 at (3, 2, 0) to beyond the pillar (6.6..7.4, 4.6..5.4).
    path = planner.plan((3.0, 2.0, 0.0), (8.2, 6.3, 0.0), L, W, others)
    assert isinstance(path, BoxPath), path
    check_motion_model(path, planner.params)
    for pose in dense_poses(path):
        quad = corners(pose)
        assert wall_gap(fp, quad) >= planner.params.box_clearance_m
        for o in others:
            assert poly_gap(quad, corners(o.pose, o.length_m, o.width_m)) >= 0.05


def test_team_of_two_pushes_only_the_long_faces():
    path = BoxPlanner(None, R, PARAMS).plan((0, 0, 0), (3, 0.5, 0.3), L, W, team_size=2)
    assert isinstance(path, BoxPath)
    check_motion_model(path, PathParams(), team_size=2)


@pytest.mark.parametrize("team_size", [1, 2])
def test_a_turn_of_almost_nothing_is_left_to_the_translation(team_size):
    # A box seen 0.02 deg off its goal heading: one translation that ends on the goal heading,
    # no turn in place (for a team, a turn is a couple: both would dock again for nothing).
    start = (3.0, 2.0, math.radians(-0.02))
    path = BoxPlanner(None, R, PARAMS).plan(start, (3.0, 4.5, 0.0), 1.2, 0.6,
                                            team_size=team_size)
    assert path.kinds == (TRANSLATE,) and path.faces == (3,)
    assert path.waypoints[-1] == pytest.approx([3.0, 4.5, 0.0], abs=1e-3)
    # A turn just above the threshold is still a segment of its own.
    turned = (3.0, 2.0, -2.0 * PARAMS.min_turn_rad)
    path = BoxPlanner(None, R, PARAMS).plan(turned, (3.0, 4.5, 0.0), 1.2, 0.6,
                                            team_size=team_size)
    assert ROTATE in path.kinds
    assert path.waypoints[-1] == pytest.approx([3.0, 4.5, 0.0], abs=1e-3)


def test_two_small_turns_do_not_add_up_to_a_larger_one_left_out():
    # 1.8 deg between the start and goal headings, the goal at a bearing 0.9 deg off the box's
    # +y axis: each of the two turns of the straight shot is under 1 deg, but together they
    # are not; the box must still end on its goal heading.
    goal = (3.0 + 2.5 * math.cos(math.radians(90.9)), 2.0 + 2.5 * math.sin(math.radians(90.9)),
            math.radians(1.8))
    path = BoxPlanner(None, R, PARAMS).plan((3.0, 2.0, 0.0), goal, L, W)
    check_motion_model(path, PARAMS)
    assert path.waypoints[-1] == pytest.approx(list(goal), abs=1e-6)
    assert ROTATE in path.kinds


def test_a_short_residual_ends_on_the_goal_heading():
    # After a push, 4 cm short and 0.3 deg turned: the rest is one short translation.
    path = BoxPlanner(None, R, PARAMS).plan((3.0, 4.46, 0.005), (3.0, 4.5, 0.0), L, W)
    assert path.kinds == (TRANSLATE,)
    assert path.waypoints[-1] == pytest.approx([3.0, 4.5, 0.0], abs=1e-3)


def test_a_team_leaves_a_small_residual_across_its_faces():
    # The heavy box after its push, 1.5 cm beside and 3 cm short of its goal: a team (long faces
    # only) pushes the 3 cm and leaves the 1.5 cm (inside the 3 cm aim) rather than turn the
    # box to crab it in; one robot, which can push any face, takes the box to the goal itself.
    start, goal = (2.985, 4.47, 0.0), (3.0, 4.5, 0.0)
    team = BoxPlanner(None, R, PARAMS).plan(start, goal, 1.2, 0.6, team_size=2)
    assert team.kinds == (TRANSLATE,) and team.faces == (3,)
    assert team.waypoints[-1] == pytest.approx([2.985, 4.5, 0.0], abs=1e-3)
    one = BoxPlanner(None, R, PARAMS).plan(start, goal, 1.2, 0.6)
    assert one.waypoints[-1] == pytest.approx([3.0, 4.5, 0.0], abs=1e-3)
    # Beyond skip_residual_m across, the team still gets the whole goal.
    far = BoxPlanner(None, R, PARAMS).plan((2.95, 4.47, 0.0), goal, 1.2, 0.6, team_size=2)
    assert far.waypoints[-1] == pytest.approx([3.0, 4.5, 0.0], abs=1e-3)


def test_team_offsets_split_the_face():
    assert team_offsets(1, L, W, 1) == [0.0]
    assert team_offsets(1, L, W, 2) == [pytest.approx(-0.25), pytest.approx(0.25)]


def test_refuses_a_goal_inside_an_obstacle(dense):
    sc, fp, planner = dense
    out = planner.plan((3.0, 2.0, 0.0), (7.0, 5.0, 0.0), L, W)  # the pillar's centre
    assert isinstance(out, Refusal) and not out
    assert "inside a wall or obstacle" in out.reason


def test_refuses_a_goal_outside_the_arena(default_planner):
    out = default_planner.plan((3.0, 2.0, 0.0), (12.0, 2.0, 0.0), L, W)
    assert isinstance(out, Refusal) and "outside the arena" in out.reason


def test_refuses_a_goal_against_a_wall(default_planner):
    out = default_planner.plan((3.0, 2.0, 0.0), (5.0, 0.27, 0.0), L, W)
    assert isinstance(out, Refusal) and "of a wall" in out.reason


def test_refuses_a_goal_overlapping_a_box(default_planner):
    other = Rect((6.0, 2.0, 0.0), 1.0, 0.5)
    out = default_planner.plan((3.0, 2.0, 0.0), (6.3, 2.1, 0.2), L, W, [other])
    assert isinstance(out, Refusal) and "overlaps obstacle box 0" in out.reason


def test_refuses_when_no_robot_fits_behind_any_face():
    fence = [Rect((0, 0.55, 0), 3, 0.2), Rect((0, -0.55, 0), 3, 0.2), Rect((0.85, 0, 0), 0.2, 3),
             Rect((-0.85, 0, 0), 0.2, 3)]
    out = BoxPlanner(None, R, PARAMS).plan((0, 0, 0), (3, 0, 0), L, W, fence)
    assert isinstance(out, Refusal) and "room for the robot" in out.reason


def test_refuses_when_a_partition_leaves_no_way_through():
    arena = Outline(points=((0, 0), (10, 0), (10, 8), (0, 8)))
    wall = Outline(points=((4.9, 0.0), (5.1, 0.0), (5.1, 7.6), (4.9, 7.6)))  # 0.4 m gap at top
    planner = BoxPlanner(FloorPlan.from_outlines([arena, wall]), R,
                         PathParams(max_expansions=600))
    out = planner.plan((2.0, 4.0, 0.0), (8.0, 4.0, 0.0), L, W)
    assert isinstance(out, Refusal) and "no path found" in out.reason


def test_a_box_with_a_robot_stopped_against_it_is_planned_away_from_it():
    # A robot that died pushing face 2 stands against it: the box can still leave, never closer.
    from robots.box_path import Rect, plan_box_path
    from robots.floor_plan import FloorPlan
    from fleet.robot_config import floor_plan
    from world_sim.scenario import load as load_scenario
    from support import REPO

    fp = FloorPlan.from_outlines(floor_plan(load_scenario(REPO / "scenarios" / "push.toml")))
    wreck = Rect((2.3, 2.0, 0.0), 0.4, 0.4)
    path = plan_box_path((3.0, 2.0, 0.0), (5.5, 2.0, 0.0), 1.0, 0.5, fp, [wreck])
    assert path, path
    assert path.faces[0] != 2  # not from where the robot stands
    np.testing.assert_allclose(path.waypoints[-1], [5.5, 2.0, 0.0], atol=1e-9)
