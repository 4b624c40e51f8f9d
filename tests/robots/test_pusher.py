"""The pushing controller: its phases, and pushes simulated in the world (bench/push_sim.py:
the world's physics, wheel commands through the fleet's lag, the box pose as a noisy 10 Hz
estimate). The runs are deterministic (seeded); the thresholds are the task's own: the truth
within 5 cm and 5 deg, within 240 sim s."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench import push_sim
from robots import pusher as pm
from robots.box_path import Rect
from robots.pusher import PushJob, PushParams, Pusher
from world_sim import scenario

TOL_M, TOL_DEG, BUDGET_S = 0.05, 5.0, 240.0
# Plans bounded by their expansion count only, not by the wall clock (a loaded machine must
# not change a run); the plans here take a few ms and well under the cap.
PARAMS = PushParams()


def test_phases_are_the_documented_strings():
    assert pm.PHASES == ("approach", "push", "reposition", "wait", "done", "stalled", "failed")


def test_start_plans_or_says_why_not():
    p = Pusher(PushParams(), 0.2, None)
    assert p.start(PushJob(1.0, 0.5, (3.0, 0.0, 0.0)), (0.0, 0.0, 0.0)) is None
    assert p.phase == "approach"
    why = p.start(PushJob(1.0, 0.5, (3.0, 0.0, 0.0)), (0.0, 0.0, 0.0),
                  obstacles=[Rect((3.0, 0.2, 0.0), 1.0, 0.5)])
    assert why and "overlaps" in why
    step = p.step(0.0, (-2.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert step.phase == "failed" and step.command.v_m_s == 0.0 and why in step.reason


def test_approach_stops_for_something_unplanned_ahead():
    p = Pusher(PushParams(), 0.2, None)
    assert p.start(PushJob(1.0, 0.5, (3.0, 0.0, 0.0)), (0.0, 0.0, 0.0)) is None
    free = p.step(0.0, (-3.0, 0.0, 0.0), (0.0, 0.0, 0.0), points_base=np.zeros((0, 2)))
    assert free.phase == "approach" and free.command.v_m_s > 0.0
    blocked = p.step(0.02, (-3.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                     points_base=np.array([[0.35, 0.0], [0.4, 0.05]]))  # 15 cm off
    assert blocked.phase == "approach" and blocked.command.v_m_s == 0.0


def test_a_wreck_planned_round_is_passed_slowly_and_stops_only_on_touching():
    # Something 15 cm ahead stops the approach; when it is a robot that left the fleet (a
    # wreck, planned round with the path's clearance), the robot passes it at docking speed,
    # and stops only 3 cm from it.
    pts = np.array([[0.35, 0.22], [0.37, 0.21]])
    wreck = Rect((-2.5, 0.45, 0.0), 0.4, 0.4)
    plain = Pusher(PushParams(), 0.2, None)
    plain.start(PushJob(1.0, 0.5, (3.0, 0.0, 0.0)), (0.0, 0.0, 0.0), obstacles=[wreck])
    assert plain.step(0.0, (-3.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                      points_base=pts).command.v_m_s == 0.0
    p = Pusher(PushParams(), 0.2, None)
    p.start(PushJob(1.0, 0.5, (3.0, 0.0, 0.0)), (0.0, 0.0, 0.0), wrecks=[wreck])
    slow = p.step(0.0, (-3.0, 0.0, 0.0), (0.0, 0.0, 0.0), points_base=pts)
    assert slow.phase == "approach" and 0.0 < slow.command.v_m_s <= PARAMS.dock_speed_m_s
    touching = p.step(0.02, (-3.0, 0.0, 0.0), (0.0, 0.0, 0.0), points_base=pts - [0.13, 0.0])
    assert touching.command.v_m_s == 0.0


def test_a_wreck_seen_elsewhere_before_docking_is_planned_round_again():
    # The box (1 x 0.5 at the origin) goes 3 m along +x, pushed on its -x face. A wreck
    # thought clear of that face is seen standing behind it: the path is planned again, on
    # another face.
    p = Pusher(PushParams(), 0.2, None)
    p.start(PushJob(1.0, 0.5, (3.0, 0.0, 0.0)), (0.0, 0.0, 0.0),
            wrecks=[Rect((-1.6, 1.2, 0.0), 0.4, 0.4)])
    assert p.path.faces[0] == 2
    p.set_wrecks([Rect((-1.6, 1.22, 0.0), 0.4, 0.4)])  # a couple of cm: the same place
    assert p.step(0.0, (-2.0, 1.5, 0.0), (0.0, 0.0, 0.0)).reason == ""
    p.set_wrecks([Rect((-0.71, 0.0, 0.0), 0.4, 0.4)])  # flush with the -x face
    step = p.step(0.1, (-2.0, 1.5, 0.0), (0.0, 0.0, 0.0))
    assert step.reason == "re-planned: a wreck seen elsewhere", step
    assert p.path is not None and p.path.faces[0] != 2


def test_a_new_path_refused_keeps_the_old_one_and_is_asked_for_again_until_refused_s():
    # A wreck sighted where the box estimate (the map's, stale) says the box is: no path from
    # that picture, which the next fits of the box will mend. The robot keeps its path and
    # asks again every replan_every_s; refused for refused_s, the push fails.
    def job():
        p = Pusher(PushParams(), 0.2, None)
        p.start(PushJob(1.0, 0.5, (3.0, 0.0, 0.0)), (0.0, 0.0, 0.0),
                wrecks=[Rect((-1.6, 1.2, 0.0), 0.4, 0.4)])
        return p, p.path
    inside = [Rect((0.0, 0.1, 0.0), 0.4, 0.4)]
    p, path = job()
    p.set_wrecks(inside)
    step = p.step(0.0, (-2.0, 1.5, 0.0), (0.0, 0.0, 0.0))
    assert step.phase == "approach" and "keeps its own" in step.reason, step
    assert p.path is path and p.replans == 1
    t = 0.0
    while t < PARAMS.refused_s - 0.5:
        t += 0.25
        step = p.step(t, (-2.0, 1.5, 0.0), (0.0, 0.0, 0.0))
        assert step.phase == "approach", (t, step)
    assert p.replans == 1 + int(PARAMS.refused_s - 0.5)  # asked again once a second
    step = p.step(PARAMS.refused_s + 0.5, (-2.0, 1.5, 0.0), (0.0, 0.0, 0.0))
    assert step.phase == "failed" and ("no path" in step.reason or "room" in step.reason), step
    # The wreck placed again clear of the box: the next ask plans a path from there.
    p, path = job()
    p.set_wrecks(inside)
    p.step(0.0, (-2.0, 1.5, 0.0), (0.0, 0.0, 0.0))
    p.set_wrecks([Rect((-0.9, 1.5, 0.0), 0.4, 0.4)])
    step = p.step(1.0, (-2.0, 1.5, 0.0), (0.0, 0.0, 0.0))
    assert step.phase == "reposition" and step.reason.startswith("re-planned"), step
    assert p.path is not path
    assert p.step(30.0, (-2.0, 1.5, 0.0), (0.0, 0.0, 0.0)).phase != "failed"


def test_a_box_fitted_turned_from_where_its_path_began_is_planned_again_before_docking():
    # Planned from the map's pose (heading 0), the box is fitted on the way at 12 deg (turned
    # by a pusher that died): the contact point of the old plan is not where the face is, so
    # the path is planned again from the fit. A few degrees off is no reason to.
    p = Pusher(PushParams(), 0.2, None)
    p.start(PushJob(1.0, 0.5, (0.0, 3.0, 0.0)), (0.0, 0.0, 0.0))
    assert p.path.faces[0] == 3 and p.path.waypoints[0][2] == 0.0
    near = (0.0, 0.0, math.radians(5.0))
    assert p.step(0.0, (0.0, -2.0, math.pi / 2), near).reason == ""
    turned = (0.0, 0.0, math.radians(12.0))
    held = p.step(0.1, (0.0, -2.0, math.pi / 2), turned)  # within replan_every_s of the plan
    assert (held.phase, held.reason, held.command.v_m_s) == (
        "reposition", "box not where its path begins", 0.0)
    step = p.step(1.1, (0.0, -2.0, math.pi / 2), turned)
    assert step.reason == "re-planned: box not where its path begins", step
    assert p.path.waypoints[0][2] == pytest.approx(math.radians(12.0))
    assert p.step(1.2, (0.0, -2.0, math.pi / 2), turned).reason == step.reason  # once
    assert p.replans == 1
    # 15 cm across the way it goes: the same.
    p.step(3.0, (0.0, -2.0, math.pi / 2), (0.15, 0.0, math.radians(12.0)))
    assert p.replans == 2 and p.path.waypoints[0][0] == pytest.approx(0.15)


def test_a_box_already_at_its_target_is_done():
    p = Pusher(PushParams(), 0.2, None)
    p.start(PushJob(1.0, 0.5, (3.0, 0.0, 0.0)), (3.01, 0.0, 0.01))
    assert p.step(0.0, (0.0, 0.0, 0.0), (3.01, 0.0, 0.01)).phase == "done"


def test_a_robot_that_makes_no_headway_gives_its_task_up():
    # The robot never gets anywhere (its estimate of the box stays where it was, as a track
    # gone wrong would): after acquiesce_s it fails with the reason, and not before.
    p = Pusher(PushParams(), 0.2, None)
    p.start(PushJob(1.0, 0.5, (3.0, 0.0, 0.0)), (0.0, 0.0, 0.0))
    t = 0.0
    while t < PARAMS.acquiesce_s - 1.0:
        assert p.step(t, (-3.0, 0.0, 0.0), (0.0, 0.0, 0.0)).phase != "failed", p.reason
        t += 0.5
    while t < PARAMS.acquiesce_s + 2.0:
        step = p.step(t, (-3.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        t += 0.5
    assert step.phase == "failed" and "no nearer its goal in 90 s" in step.reason
    assert step.command.v_m_s == 0.0


def _assert_delivered(res: push_sim.RunResult):
    for t in res.tasks:
        assert t.phase == "done", (t.robot_id, t.phase, t.reason)
        assert t.error_m <= TOL_M and t.error_deg <= TOL_DEG, t
        assert t.time_s <= BUDGET_S
    assert res.robot_contacts == 0


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_one_robot_delivers_a_box_in_the_default_world(seed):
    sc = scenario.load(scenario.DEFAULT_SCENARIO)
    tasks = push_sim.draw_tasks(sc, np.random.default_rng(seed), n_boxes=1)
    res = push_sim.run_case(sc, tasks, seed, BUDGET_S, PARAMS)
    _assert_delivered(res)
    # Goals are 2-4 m away with up to 90 deg to turn.
    b = sc.boxes[sc.box_ids.index(tasks[0].box_id)]
    assert 2.0 <= math.dist(b.pose[:2], tasks[0].target[:2]) <= 4.0


def test_three_robots_push_three_boxes_at_once_without_touching():
    sc = scenario.load(scenario.DEFAULT_SCENARIO)
    tasks = push_sim.draw_tasks(sc, np.random.default_rng(5), n_boxes=3)
    assert len(tasks) == 3
    _assert_delivered(push_sim.run_case(sc, tasks, 5, BUDGET_S, PARAMS))


def test_two_robots_deliver_the_heavy_box():
    res = push_sim.heavy_run(0, BUDGET_S, PARAMS)
    assert len(res.tasks) == 2
    _assert_delivered(res)
    # Each robot pushes with at most its traction, 0.8 * 10 kg * g, about 78 N; the box needs 98 N.
    assert res.force_mean_n < 78.5


def test_one_robot_stalls_on_the_heavy_box():
    sc = push_sim.heavy_scenario(0)
    goal = (4.0, 6.5, 0.0)  # straight along +y: a push on face 3
    res = push_sim.run_case(sc, [push_sim.Task("r1", "h1", goal)], 0, 90.0, PARAMS)
    t = res.tasks[0]
    assert t.phase == "stalled" and "too heavy or blocked" in t.reason
    assert t.time_s < 90.0 and not t.delivered


def test_a_team_without_go_waits_at_its_contact_points():
    sc = push_sim.heavy_scenario(1)
    goal = (4.0, 6.5, 0.0)
    tasks = [push_sim.Task("r1", "h1", goal, 0, 2), push_sim.Task("r2", "h1", goal, 1, 2)]
    res = push_sim.run_case(sc, tasks, 1, 45.0, PARAMS, go_after_s=math.inf)
    assert [t.phase for t in res.tasks] == ["wait", "wait"]
    assert all(t.error_m == pytest.approx(2.5, abs=0.01) for t in res.tasks)  # never pushed
    assert res.robot_contacts == 0


def test_two_robots_deliver_the_heavy_box_with_go_kept_from_the_start():
    # As a dispatcher that only forms the team: go stays true, so a member that docks first
    # presses alone on a box it cannot move until its teammate comes round (seed 7: ~30 s).
    res = push_sim.heavy_run(7, BUDGET_S, PARAMS, latch_go=True)
    _assert_delivered(res)


def _push_unseen(carry: bool, steps: int = 100, dt: float = 0.02):
    """A robot docked on the -x face pushes a box its laser does not fit (the estimate only
    moves by :meth:`Pusher.carried`, or not at all): the robot's pose, the last command and
    the box estimate after ``steps`` ticks (the robot moves as commanded)."""
    p = Pusher(PushParams(), 0.2, None)
    assert p.start(PushJob(1.0, 0.5, (3.0, 0.0, 0.0)), (0.0, 0.0, 0.0)) is None
    robot = np.array([-0.5 - 0.2 - 0.005, 0.0, 0.0])  # touching face 2 (-x)
    box = np.zeros(3)
    step = None
    for k in range(steps):
        if carry:
            box[:2] += p.carried(robot, box)
        step = p.step(k * dt, robot, box, go=True)
        v, w = step.command.v_m_s, step.command.omega_rad_s
        robot = robot + dt * np.array([v * math.cos(robot[2]), v * math.sin(robot[2]), w])
    return robot, step, box


def test_a_pushing_robot_carries_the_box_estimate_it_cannot_fit():
    # Docked, the face fills the scan and a team mate hides its far end: no fit for seconds.
    # With its estimate standing still, the robot took itself for inside the box and stopped
    # pressing (the team mate alone slipped against a box too heavy for it).
    robot, step, box = _push_unseen(carry=False)
    assert step.phase == "push" and step.command.v_m_s < 0.05
    assert robot[0] < -0.5  # it stopped some 13 cm "inside" the box it took for standing
    robot, step, box = _push_unseen(carry=True)
    assert step.phase == "push" and step.command.v_m_s > 0.15, step
    assert robot[0] > -0.3  # moved on with the box
    # the box estimate keeps its face on the robot's front
    assert abs((robot[0] + 0.2) - (box[0] - 0.5)) < 0.02


def _drive(robot, step, dt: float):
    v, w = step.command.v_m_s, step.command.omega_rad_s
    return robot + dt * np.array([v * math.cos(robot[2]), v * math.sin(robot[2]), w])


def _pushed_to_the_goal(team_size: int = 1, dt: float = 0.02):
    """A robot docked on the -x face of a box at the origin pushes it (the box moving with the
    robot, as :meth:`Pusher.carried` moves its estimate) to the target (0.3, 0, 0); returns the
    pusher, the robot pose, the box and the time once the path is finished."""
    p = Pusher(PushParams(), 0.2, None)
    assert p.start(PushJob(1.0, 0.5, (0.3, 0.0, 0.0), team_size=team_size), (0.0, 0.0, 0.0)) is None
    robot = np.array([-0.5 - 0.2 - 0.002, 0.0, 0.0])
    box = np.zeros(3)
    k = 0
    while p.phase in ("approach", "push") and k < 2000:
        box[:2] += p.carried(robot, box)
        step = p.step(k * dt, robot, box.copy(), go=True)
        robot = _drive(robot, step, dt)
        k += 1
    return p, robot, box, k * dt


def test_the_end_of_a_push_is_checked_from_a_look_across_the_push_direction():
    # Docked, the box hides the walls ahead and the laser does not see behind: the pose along
    # the push ran on slipping odometry (heavy seed 2: both members 6-7 cm ahead of the truth,
    # the box stopped 8 cm short and was declared delivered). So the robot backs off, turns
    # along the face (the walls across the push direction in view), then faces the box again,
    # and says done only after that.
    p, robot, box, t = _pushed_to_the_goal()
    assert p.phase == "reposition" and p.reason == "backing off to check the box"
    dt, stages, headings = 0.02, [], []
    while p.phase == "reposition" and t < 30.0:
        step = p.step(t, robot, box.copy(), go=True)
        stages.append(p._stage)
        headings.append(robot[2])
        robot = _drive(robot, step, dt)
        t += dt
    assert p.phase == "done" and p.looks == 1
    order = [s for i, s in enumerate(stages) if i == 0 or stages[i - 1] != s]
    assert order[:3] == ["check", "look", "refit"]
    looked = [h for h, s in zip(headings, stages) if s == "look"]
    assert max(abs(math.remainder(h, 2 * math.pi)) for h in looked) > math.radians(85.0)
    assert abs(math.remainder(robot[2], 2 * math.pi)) < math.radians(3.0)  # facing the box
    assert p.step(t, robot, box, go=True).phase == "done"


def test_a_team_member_inside_by_a_carried_estimate_looks_again_before_done():
    # Heavy seed 3: a team mate's check took the go away; the member, waiting, found its
    # carried estimate inside the aim and said done at once, never looking again.
    # the heavy box (1.2 x 0.6 m) pushed 0.3 m along +y on its -y face by slot 1 of 2
    p2 = Pusher(PushParams(), 0.2, None)
    assert p2.start(PushJob(1.2, 0.6, (0.0, 0.3, 0.0), team_size=2, slot=1),
                    (0.0, 0.0, 0.0)) is None
    box2 = np.zeros(3)
    pt, n, _, _ = p2._points(box2, p2._contact(), 0.002)  # docked at its slot
    robot2 = np.array([pt[0], pt[1], math.atan2(-n[1], -n[0])])
    k = 0
    while p2.phase in ("approach", "push") and box2[1] < 0.25 and k < 2000:
        box2[:2] += p2.carried(robot2, box2)
        robot2 = _drive(robot2, p2.step(k * 0.02, robot2, box2.copy(), go=True), 0.02)
        k += 1
    assert p2.phase == "push"
    box2[1] = 0.3  # inside the aim, seen while the go is withdrawn
    assert p2.step(k * 0.02, robot2, box2, go=False).phase == "wait"
    step = p2.step(k * 0.02 + 0.02, robot2, box2, go=False)
    assert step.phase == "reposition" and p2._stage == "check"


def test_a_look_that_found_the_box_short_stands_until_the_box_is_pushed_again():
    # Heavy seed 19: the look found the box 3.6 cm off (aim 3 cm); on the way back to dock,
    # the estimate at rest wobbled to 2.8 cm, inside, and sent the members to look again, and
    # again, for 90 s, never pushing the 1 cm left.
    p, robot, box, t = _pushed_to_the_goal()
    short = np.array([0.3 - 0.036, 0.0, 0.0])
    while p.phase == "reposition" and p.reason == "backing off to check the box" and t < 30.0:
        robot = _drive(robot, p.step(t, robot, short.copy(), go=True), 0.02)
        t += 0.02
    assert p.phase == "reposition" and p.reason.endswith("short of the goal (checked)"), p.reason
    inside = np.array([0.3 - 0.028, 0.0, 0.0])
    for _ in range(50):
        step = p.step(t, robot, inside.copy(), go=True)
        assert p._stage not in ("check", "look", "refit") and step.phase != "done"
        robot = _drive(robot, step, 0.02)
        t += 0.02


def test_a_box_already_at_its_target_is_done_without_a_look():
    p = Pusher(PushParams(), 0.2, None)
    p.start(PushJob(1.0, 0.5, (3.0, 0.0, 0.0), team_size=2), (3.01, 0.0, 0.01))
    assert p.step(0.0, (2.0, 0.0, 0.0), (3.01, 0.0, 0.01), go=False).phase == "done"
    assert p.looks == 0


def test_a_team_leaves_a_residual_across_its_faces_only_inside_the_jobs_aim():
    # 1.5 cm beside and 3 cm short: within a 5 cm tolerance (aim 3 cm) the team leaves the
    # 1.5 cm; within a 2 cm one (aim 1.2 cm) it cannot, and the path ends on the target.
    for tol, end_x in ((0.05, 2.985), (0.02, 3.0)):
        p = Pusher(PushParams(), 0.2, None)
        job = PushJob(1.2, 0.6, (3.0, 4.5, 0.0), tolerance_m=tol, team_size=2)
        assert p.start(job, (2.985, 4.47, 0.0)) is None
        assert p.path.waypoints[-1][:2] == pytest.approx([end_x, 4.5], abs=1e-3), tol
