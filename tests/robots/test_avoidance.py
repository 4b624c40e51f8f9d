"""ORCA (robots/avoidance.py): the half-planes, the linear program, the diff-drive command, and
the robot core driving round a neighbour it heard of."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol import messages as m
from protocol.messages import DEFAULT_FACE_COLOURS
from robots import label_calibration
from robots.avoidance import (Agent, Avoidance, Line, Neighbour, OrcaParams, inflated_radius,
                              orca_line, predict, safe_velocity, solve, unicycle)
from robots.behaviour import Command, State
from robots.core import RobotConfig, RobotCore
from robots.odometry import OdometryParams

P = OrcaParams()
R = 0.2  # the robots' radius


def _norm(v):
    return math.hypot(v[0], v[1])


def _toward(p, goal, speed):
    d = (goal[0] - p[0], goal[1] - p[1])
    n = _norm(d)
    return (0.0, 0.0) if n < 1e-9 else (d[0] / n * min(speed, n / 0.1), d[1] / n * min(speed, n / 0.1))


def _holonomic(starts, goals, committed=(), speed=0.35, dt=0.05, steps=400, params=P):
    """Discs that each run ORCA against the others every ``dt`` (committed ones drive straight
    to their goals); the smallest distance between any two centres."""
    pos = [tuple(s) for s in starts]
    vel = [(0.0, 0.0)] * len(pos)
    closest = math.inf
    for _ in range(steps):
        new = []
        for i, p in enumerate(pos):
            pref = _toward(p, goals[i], speed)
            if i in committed:
                new.append(pref)
                continue
            me = Agent(p, vel[i], R)
            others = [Agent(q, vel[j], R, committed=j in committed)
                      for j, q in enumerate(pos) if j != i]
            new.append(safe_velocity(me, pref, others, 0.5, params).velocity)
        vel = new
        pos = [(p[0] + v[0] * dt, p[1] + v[1] * dt) for p, v in zip(pos, vel)]
        for i in range(len(pos)):
            for j in range(i):
                closest = min(closest, _norm((pos[i][0] - pos[j][0], pos[i][1] - pos[j][1])))
    return pos, closest


def test_head_on_swap_never_closer_than_the_radii_and_both_arrive():
    goals = [(3.0, 0.0), (0.0, 0.0)]
    pos, closest = _holonomic([(0.0, 0.0), (3.0, 0.0)], goals)  # exactly: passing right
    assert closest >= 2 * R - 1e-6
    for p, g in zip(pos, goals):
        assert _norm((p[0] - g[0], p[1] - g[1])) < 0.02


def test_four_robots_crossing_through_the_middle_never_touch():
    starts = [(0.0, 0.0), (3.0, 0.0), (1.5, -1.5), (1.5, 1.5)]  # exactly: a roundabout
    goals = [starts[1], starts[0], starts[3], starts[2]]
    pos, closest = _holonomic(starts, goals, steps=600)
    assert closest >= 2 * R - 1e-6
    for p, g in zip(pos, goals):
        assert _norm((p[0] - g[0], p[1] - g[1])) < 0.02


def test_passing_a_committed_robot_gives_all_the_way():
    # Robot 0 pushes along +x and keeps its line; robot 1 crosses its path head-on.
    starts, goals = [(0.0, 0.0), (3.0, 0.05)], [(3.0, 0.0), (0.0, 0.05)]
    pos, closest = _holonomic(starts, goals, committed={0}, speed=0.25)
    assert closest >= 2 * R - 1e-6
    assert pos[0] == pytest.approx(goals[0], abs=1e-6)  # never deflected
    # Taking only its half against a robot that does not give way, it would touch.
    half = OrcaParams()
    line_full = orca_line(Agent((0.0, 0.0), (0.25, 0.0), R), Agent((1.0, 0.0), (-0.25, 0.0), R,
                                                                  committed=True), half)
    line_half = orca_line(Agent((0.0, 0.0), (0.25, 0.0), R), Agent((1.0, 0.0), (-0.25, 0.0), R),
                          half)
    shift_full = _norm((line_full.point[0] - 0.25, line_full.point[1]))
    shift_half = _norm((line_half.point[0] - 0.25, line_half.point[1]))
    assert shift_full == pytest.approx(2 * shift_half)


def test_the_permitted_half_plane_keeps_the_relative_velocity_out_of_the_obstacle():
    me, other = Agent((0.0, 0.0), (0.3, 0.0), R), Agent((1.5, 0.1), (-0.3, 0.0), R, True)
    line = orca_line(me, other, P)
    v, ok = solve([line], (0.3, 0.0), 0.5)
    assert ok
    # Relative motion at v - v_other for the horizon stays beyond the combined radius.
    rel = (v[0] - other.velocity[0], v[1] - other.velocity[1])
    ts = np.linspace(0.0, P.time_horizon_s, 200)
    d = np.hypot(1.5 - rel[0] * ts, 0.1 - rel[1] * ts)
    assert d.min() >= 2 * R - 1e-6


def test_nobody_near_keeps_the_preferred_velocity():
    out = safe_velocity(Agent((0, 0), (0.3, 0), R), (0.3, 0.0), [Agent((5.0, 0), (0, 0), R)],
                        0.5, P)
    assert out.velocity == (0.3, 0.0) and out.feasible and out.constraints == 0


def test_infeasible_degrades_to_the_least_violation_within_the_speed_limit():
    # Squeezed from both sides faster than it may move: no velocity meets both.
    me = Agent((0.0, 0.0), (0.0, 0.0), R)
    others = [Agent((0.45, 0.0), (-1.0, 0.0), R, True), Agent((-0.45, 0.0), (1.0, 0.0), R, True)]
    out = safe_velocity(me, (0.3, 0.0), others, 0.1, P)
    assert not out.feasible
    assert _norm(out.velocity) <= 0.1 + 1e-9
    lines = [orca_line(me, o, P) for o in others]
    worst = [-((ln.point[0] - out.velocity[0]) * ln.direction[1]
               - (ln.point[1] - out.velocity[1]) * ln.direction[0]) for ln in lines]
    assert worst[0] == pytest.approx(worst[1], abs=1e-9)  # the compromise: each violated alike
    # Already overlapping, it leads straight apart.
    out = safe_velocity(me, (0.0, 0.0), [Agent((0.3, 0.0), (0.0, 0.0), R, True)], 0.5, P)
    assert out.velocity[0] < -0.3


def test_solve_with_parallel_contradicting_lines_stays_finite():
    lines = [Line((0.0, 0.2), (1.0, 0.0)), Line((0.0, -0.2), (-1.0, 0.0))]  # y >= 0.2, y <= -0.2
    v, ok = solve(lines, (0.1, 0.0), 0.5)
    assert not ok and all(math.isfinite(c) for c in v) and _norm(v) <= 0.5 + 1e-9
    assert v[1] == pytest.approx(0.0, abs=1e-6)


def test_inflated_radius_grows_with_the_largest_sigma_and_is_capped():
    assert inflated_radius(0.2, np.zeros((2, 2)), P) == pytest.approx(0.2 + P.margin_m)
    Pxy = np.array([[0.01**2, 0.0], [0.0, 0.03**2]])
    assert inflated_radius(0.2, Pxy, P) == pytest.approx(0.2 + P.margin_m + 2 * 0.03)
    rot = np.array([[math.cos(0.7), -math.sin(0.7)], [math.sin(0.7), math.cos(0.7)]])
    assert inflated_radius(0.2, rot @ Pxy @ rot.T, P) == pytest.approx(0.2 + P.margin_m + 0.06)
    assert inflated_radius(0.2, np.eye(2), P) == pytest.approx(0.2 + P.margin_m + P.max_inflation_m)


def test_predict_moves_a_neighbour_along_its_line_and_its_arc():
    n = Neighbour(1.0, (1.0, 2.0, math.pi / 2), ((0.0, 0.0), (0.0, 0.0)), 0.2)
    pos, vel = predict(n, 1.5)
    assert pos == pytest.approx((1.0, 2.1)) and vel == pytest.approx((0.0, 0.2), abs=1e-12)
    arc = Neighbour(0.0, (0.0, 0.0, 0.0), ((0.0, 0.0), (0.0, 0.0)), 0.5, 0.5)  # radius 1 m
    pos, vel = predict(arc, 2 * math.pi)  # half a circle about (0, 1)
    assert pos == pytest.approx((0.0, 2.0), abs=1e-9)
    assert vel == pytest.approx((-0.5, 0.0), abs=1e-9)


def test_unicycle_only_slows_and_steers():
    v, w = unicycle((0.3, 0.03), 0.0, 0.2, 0.1, P)  # safe velocity 6 deg left, faster
    assert v == pytest.approx(0.2)
    assert w == pytest.approx(0.1 + P.heading_gain_per_s * math.atan2(0.03, 0.3))
    assert unicycle((0.3, 0.1), 0.0, 0.0, 0.0, P, v_max=0.2)[0] == pytest.approx(0.2)  # dodging
    v, w = unicycle((-0.3, 0.0), 0.0, 0.3, 0.0, P)  # straight back: stop, turn at most max
    assert v == 0.0 and abs(w) == pytest.approx(P.max_turn_rad_s)
    assert unicycle((0.0, 0.0), 0.0, 0.0, 0.4, P) == (0.0, 0.4)  # nowhere safer: turn on
    assert unicycle((0.3, 0.0), 0.0, -0.1, 0.0, P) == (-0.1, 0.0)  # backing off: kept


def _drive(a: Avoidance, a_pose, b_pose, b_v, dt=0.04, steps=300, goal=None):
    """Robot A (a unicycle running ``a``) drives to ``goal``; B drives straight at ``b_v``
    publishing its pose every 0.1 s. The smallest centre distance and A's end."""
    x, y, th = a_pose
    bx, by, bth = b_pose
    v_a = 0.0
    closest = math.inf
    for k in range(steps):
        t = k * dt
        if k % 3 == 0:
            a.neighbour("b", Neighbour(t, (bx, by, bth), ((1e-4, 0.0), (0.0, 1e-4)), b_v))
        e = math.atan2(goal[1] - y, goal[0] - x) - th
        e = (e + math.pi) % (2 * math.pi) - math.pi
        v_w = 0.3 if abs(e) < 1.0 else 0.0
        v, w = a.command(t, (x, y, th), ((1e-4, 0.0), (0.0, 1e-4)), v_a, v_w,
                         max(-2.0, min(2.0, 3.0 * e)), clear_ahead=True)
        v_a = v
        x, y, th = x + v * dt * math.cos(th), y + v * dt * math.sin(th), th + w * dt
        bx, by = bx + b_v * dt * math.cos(bth), by + b_v * dt * math.sin(bth)
        closest = min(closest, math.hypot(bx - x, by - y))
    return closest, (x, y)


def test_a_diff_drive_robot_goes_round_a_robot_that_keeps_its_line():
    a = Avoidance(OrcaParams(), R, 0.5)
    a.committed("b", 0.0, True)
    closest, end = _drive(a, (0.0, 0.0, 0.0), (4.0, 0.02, math.pi), 0.25, goal=(4.0, 0.0))
    assert closest >= 2 * R - 1e-6
    assert a.changed > 0
    blind = Avoidance(OrcaParams(range_m=0.0), R, 0.5)  # ignores everyone: it would hit
    closest_blind, _ = _drive(blind, (0.0, 0.0, 0.0), (4.0, 0.02, math.pi), 0.25,
                              goal=(4.0, 0.0))
    assert closest_blind < 2 * R


def test_a_robot_turning_on_the_spot_moves_only_for_a_committed_one():
    # r1 stands at the origin searching (turning on the spot); b drives at it, 0.8 m away.
    def cmd(committed):
        a = Avoidance(OrcaParams(), R, 0.5)
        a.neighbour("b", Neighbour(0.0, (0.8, 0.05, math.pi), ((0.0, 0.0), (0.0, 0.0)), 0.3))
        a.committed("b", 0.0, committed)
        out = a.command(0.1, (0.0, 0.0, 0.0), ((1e-4, 0.0), (0.0, 1e-4)), 0.0, 0.0, -0.6,
                        clear_ahead=True)
        return out, a
    # b avoids (r1 stands, so b takes all of it): r1 keeps turning as it searched.
    (v, w), a = cmd(False)
    assert (v, w) == (0.0, -0.6) and a.changed == 0 and a.last is None
    # b pushes in contact and keeps its line: r1 gets out of its way.
    (v, w), a = cmd(True)
    assert a.changed == 1 and (v > 0.0 or w != -0.6)


def test_backing_up_waits_for_a_neighbour_behind_and_not_for_one_ahead():
    # r1 at the origin facing +x backs off a box at 0.12 m/s (a pusher's check); the laser
    # does not see behind. b stands turning on the spot (measuring) 0.6 m behind it: that is
    # within what 2 s of reversing covers (0.24 m between the inflated discs): r1 waits,
    # turning as it wanted; so does one behind it to the side, in the strip it sweeps. Ahead
    # of it, 1.2 m behind, or beside it a hair behind (a team mate on the same face of a box:
    # waiting for it, each waited for the other), b does not stop it, not even with both
    # discs grown by uncertain poses (sigma 5 cm: 0.33 m each) until they overlap.
    def cmd(bx, by=0.05, var=1e-4):
        P = ((var, 0.0), (0.0, var))
        a = Avoidance(OrcaParams(), R, 0.5)
        a.neighbour("b", Neighbour(0.0, (bx, by, 1.0), P, 0.0))
        return a.command(0.1, (0.0, 0.0, 0.0), P, -0.12, -0.12, 0.1)
    assert cmd(-0.6) == (0.0, 0.1)
    assert cmd(-0.3, 0.4) == (0.0, 0.1)
    assert cmd(-0.6, var=0.05**2) == (0.0, 0.1)
    assert cmd(0.6) == (-0.12, 0.1)
    assert cmd(-1.2) == (-0.12, 0.1)
    assert cmd(-0.02, 0.6) == (-0.12, 0.1)
    assert cmd(-0.05, 0.6, var=0.05**2) == (-0.12, 0.1)


def test_stale_neighbours_are_dropped():
    a = Avoidance(OrcaParams(), R, 0.5)
    a.neighbour("b", Neighbour(0.0, (0.5, 0.0, math.pi), ((0.0, 0.0), (0.0, 0.0)), 0.2))
    assert len(a.agents(0.9)) == 1
    assert a.agents(1.2) == [] and a.neighbours == {}
    # An older pose than the one known is ignored.
    a.neighbour("b", Neighbour(2.0, (0.5, 0.0, 0.0), ((0.0, 0.0), (0.0, 0.0)), 0.2))
    a.neighbour("b", Neighbour(1.9, (9.0, 0.0, 0.0), ((0.0, 0.0), (0.0, 0.0)), 0.2))
    assert a.neighbours["b"].pose[0] == 0.5


# --- the robot core with a neighbour -----------------------------------------------------------


class _Forward:
    """A behaviour that only drives straight on (the search's drive)."""

    state = State.SEARCH
    target_colour = ""
    since = 0.0

    def step(self, *_a):
        return Command(0.3, 0.0)

    def sensors_lost(self, _now):
        pass

    def sensors_back(self, _now):
        pass


def _enc(t, seq):
    return m.Encoders(stamp=t, seq=seq, source="world", robot_id="r1", left_ticks=0,
                      right_ticks=0, ticks_per_rev=1024, wheel_radius_m=0.05,
                      wheel_separation_m=0.3)


def _pose(rid, t, x, y, theta, v, seq=0):
    return m.RobotPose(stamp=t, seq=seq, source=rid, robot_id=rid,
                       pose=m.PoseCov.from_arrays(np.array([x, y, theta]), np.eye(3) * 1e-4),
                       linear_m_s=v, localisation="tracking")


def _core():
    cfg = RobotConfig(robot_id="r1", start_pose=(1.0, 2.0, 0.0),
                      odometry=OdometryParams(wheel_separation_m=0.3))
    return RobotCore(cfg, label_calibration.load().detector(DEFAULT_FACE_COLOURS),
                     behaviour=_Forward())


def _last_cmd(out):
    cmds = [o for o in out if isinstance(o, m.WheelCommand)]
    return cmds[-1] if cmds else None


def test_core_steers_round_a_neighbour_it_heard_and_ignores_its_own_pose():
    c = _core()
    cmd = _last_cmd(c.on_encoders(_enc(0.02, 1)))
    assert cmd.left_m_s == pytest.approx(0.3) and cmd.right_m_s == pytest.approx(0.3)
    c.on_robot_pose(_pose("r1", 0.02, 1.6, 2.0, math.pi, 0.0))  # its own: ignored
    assert c.avoidance.neighbours == {}
    # r2 comes head-on, 0.9 m ahead, and pushes in contact: r1 gives all the way.
    c.on_robot_pose(_pose("r2", 0.0, 1.9, 2.02, math.pi, 0.25))
    c.on_robot_task(m.TaskProgress(stamp=0.0, seq=0, source="r2", robot_id="r2", phase="push"))
    # Not yet: a pose is used once delay_s (0.1 s sim) old, as every run has heard it then.
    assert c.avoidance.agents(0.04) == []
    cmd = _last_cmd(c.on_encoders(_enc(0.12, 2)))
    assert cmd is not None and cmd.left_m_s != cmd.right_m_s  # turning away
    assert cmd.left_m_s + cmd.right_m_s < 0.6  # and not faster
    assert c.counters["avoided"] >= 1
    # Its pose goes stale (1 s sim): driving straight on again.
    cmd = _last_cmd(c.on_encoders(_enc(1.2, 3)))
    assert cmd.left_m_s == pytest.approx(0.3) and cmd.right_m_s == pytest.approx(0.3)


def test_core_pushing_in_contact_keeps_its_line():
    c = _core()
    c.tasks.phase = "push"  # as the task runner says while pushing in contact
    c.tasks.step = lambda *_a, **_k: Command(0.25, 0.0)
    c.tasks.task = object()
    c.tasks.progress = lambda stamp, seq, ready: m.TaskProgress(
        stamp=stamp, seq=seq, source="r1", robot_id="r1", phase="push")
    c.on_robot_pose(_pose("r2", 0.0, 1.7, 2.0, math.pi, 0.3))
    cmd = _last_cmd(c.on_encoders(_enc(0.12, 1)))
    assert cmd.left_m_s == pytest.approx(0.25) and cmd.right_m_s == pytest.approx(0.25)
    assert c.counters["avoided"] == 0
