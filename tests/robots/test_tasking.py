"""The robot's task runner (robots/tasking.py) with a stand-in pusher: what it does with the
pusher's look again and with the map's pose of a box it pushed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleet.robot_config import describe
from protocol import messages as m
from robots.behaviour import STOP
from robots.pusher import PushStep
from robots.tasking import LOOK_AGAIN_SIGMA, WRECK_ROLL_M, TaskRunner
from world_sim import scenario


class LookingPusher:
    """Plans nothing, stands still in ``reposition``; ``looks`` goes up when told."""

    def __init__(self) -> None:
        self.looks = 0

    def start(self, job, box_pose, obstacles, now, wrecks=()):
        return None

    def step(self, now, robot, box, go=True, points_base=None):
        return PushStep(STOP, "reposition", "backing off to check the box")


def _push_task(k, box_id, box_xy, target_xy, stamp=0.0):
    """r1's task to push its catalogue's box ``k`` (map ``box_id`` at ``box_xy``) for g1."""
    return m.Task(stamp=stamp, seq=0, source="coordinator", robot_id="r1", goal_id="g1",
                  box_id=box_id, box_pose=m.Pose2D(x=box_xy[0], y=box_xy[1], theta=0.0),
                  box_size=m.BoxSize(box_type=k.name, length_m=k.length_m, width_m=k.width_m),
                  target=m.Pose2D(x=target_xy[0], y=target_xy[1], theta=0.0), team=("r1",))


def _runner():
    sc = scenario.load(scenario.DEFAULT_SCENARIO)
    kinds = describe(sc, "r1").boxes
    pusher = LookingPusher()
    tr = TaskRunner("r1", kinds, 78.0, lambda: pusher, lambda: 0.01)
    tr.on_task(_push_task(kinds[0], "m1", (3.0, 2.0), (3.0, 4.0)), 0.0)
    return tr, pusher


def test_a_look_again_widens_the_box_estimate_once():
    tr, pusher = _runner()
    tr.tracker.P = np.diag([0.003, 0.003, 0.001]) ** 2
    tr.step(0.1, np.array([3.0, 1.4, math.pi / 2]), None)
    assert math.sqrt(tr.tracker.P[1, 1]) < 0.01  # no look yet
    pusher.looks += 1  # the pusher faces the box again after looking at the walls
    tr.step(0.2, np.array([3.0, 1.4, math.pi / 2]), None)
    sx, sy, sth = np.sqrt(np.diag(tr.tracker.P))
    assert min(sx, sy) >= LOOK_AGAIN_SIGMA[0] - 1e-9 and sth >= LOOK_AGAIN_SIGMA[1] - 1e-9
    tr.tracker.P = np.diag([0.003, 0.003, 0.001]) ** 2
    tr.step(0.3, np.array([3.0, 1.4, math.pi / 2]), None)
    assert math.sqrt(tr.tracker.P[1, 1]) < 0.01  # the same look is not taken twice


def test_the_tracker_is_told_of_the_neighbours_and_where_wrecks_may_stand():
    # A robot that died pushing may have rolled on up to WRECK_ROLL_M past its last pose (the
    # two-robot kill world, seed 3: 0.17 m, pressed on the box, whose fits took it for part of
    # the box).
    sc = scenario.load(scenario.DEFAULT_SCENARIO)
    kinds = describe(sc, "r2").boxes
    k = kinds[0]
    tr = TaskRunner("r2", kinds, 78.0, LookingPusher, lambda: 0.01)
    tr.on_task(m.Task(stamp=0.0, seq=0, source="coordinator", robot_id="r2", goal_id="g1",
                      box_id="m1", box_pose=m.Pose2D(x=4.4, y=2.0, theta=0.0),
                      box_size=m.BoxSize(box_type=k.name, length_m=k.length_m,
                                         width_m=k.width_m),
                      target=m.Pose2D(x=5.5, y=2.0, theta=0.0), team=("r2",),
                      avoid=(m.Pose2D(x=3.65, y=2.0, theta=0.0),)), 0.0)
    seen = []

    class Spy:
        def scan(self, scan, at, robots, wrecks):
            seen.append((list(robots), list(wrecks)))

    tr.tracker.scan = Spy().scan
    tr._sight_wrecks = lambda *a: None  # no scan here to look for the wreck in
    tr.on_scan(None, (None, None), robots=[(6.0, 3.0)])
    ((robots, wrecks),) = seen
    assert robots == [(6.0, 3.0)]
    wreck = np.array(wrecks)
    np.testing.assert_allclose(wreck[:, 1], 2.0)
    assert wreck[:, 0].min() == 3.65 and wreck[:, 0].max() == 3.65 + WRECK_ROLL_M


class WreckPusher(LookingPusher):
    """Records where it is told the wrecks stand; reports the phase it is given."""

    def __init__(self) -> None:
        super().__init__()
        self.wrecks, self.phase = [], "approach"

    def start(self, job, box_pose, obstacles, now, wrecks=()):
        self.wrecks = list(wrecks)
        return None

    def set_wrecks(self, wrecks):
        self.wrecks = list(wrecks)

    def step(self, now, robot, box, go=True, points_base=None):
        return PushStep(STOP, self.phase, "")


def wreck_runner(box_x: float, wreck) -> tuple[TaskRunner, WreckPusher]:
    """r2's task runner on a task to push the default world's box kind at (box_x, 2) to
    (5.5, 2), with one robot that left at ``wreck`` (x, y, theta)."""
    kinds = describe(scenario.load(scenario.DEFAULT_SCENARIO), "r2").boxes
    k = kinds[0]
    pusher = WreckPusher()
    tr = TaskRunner("r2", kinds, 78.0, lambda: pusher, lambda: 0.01)
    tr.on_task(m.Task(stamp=0.0, seq=0, source="coordinator", robot_id="r2", goal_id="g1",
                      box_id="m1", box_pose=m.Pose2D(x=box_x, y=2.0, theta=0.0),
                      box_size=m.BoxSize(box_type=k.name, length_m=k.length_m,
                                         width_m=k.width_m),
                      target=m.Pose2D(x=5.5, y=2.0, theta=0.0), team=("r2",),
                      avoid=(m.Pose2D(x=wreck[0], y=wreck[1], theta=wreck[2]),)), 0.0)
    return tr, pusher


def test_the_wreck_follows_the_box_estimate_until_this_robot_pushes():
    # Kill seed 2 in the two-robot world: the pusher died at x = 2.44 and rolled on with its box
    # 0.19 m unseen; the map, and so the task, kept the box where the push left it. Placed at
    # its last pose, the wreck left a gap at the face it stood flush with, the planner turned
    # the box into it and the box jammed.
    tr, pusher = wreck_runner(3.14, (2.44, 2.0, 0.0))

    def front(rect):
        return rect.pose[0] + 0.5 * rect.length_m

    (w,) = pusher.wrecks
    assert front(w) == pytest.approx(2.64, abs=0.011)  # flush with the box the map has
    tr.tracker.reset(np.array([3.33, 2.0, 0.0]), np.eye(3) * 1e-6, 0.0)  # its own fits
    tr.step(0.1, np.array([4.5, 2.0, math.pi]), None)
    (w,) = pusher.wrecks
    assert front(w) == pytest.approx(2.83, abs=0.011)  # flush with the box it sees
    assert w.pose[0] - 0.5 * w.length_m == pytest.approx(2.24)  # from its last pose on
    pusher.phase = "push"
    tr.step(0.2, np.array([4.5, 2.0, math.pi]), None)
    tr.tracker.reset(np.array([3.6, 2.0, 0.0]), np.eye(3) * 1e-6, 0.2)  # pushed away
    tr.step(0.3, np.array([4.5, 2.0, math.pi]), None)
    assert pusher.wrecks == [w]  # the wreck did not follow the box it no longer bounds


def test_a_wreck_seen_by_the_laser_stands_where_its_disc_is():
    # Kill seed 15: r3 died turning against its box and stood 0.13 m from its last pose,
    # turned 80 deg; a survivor docking by the wreck's old place touched it. r2 here sees r1
    # (the wreck) 0.13 m from the last pose its task names, and places it there.
    from world_sim.sampler import Sampler
    from world_sim.world import World

    sc = scenario.load(scenario.DEFAULT_SCENARIO)
    w = World(sc)
    w.teleport("r1", (2.3, 2.0, 0.48))  # beside b1's -x face (b1 at (3, 2))
    w.teleport("r2", (1.2, 2.6, -0.5))
    tr, pusher = wreck_runner(3.0, (2.24, 1.89, 1.89))
    s = Sampler(w)
    while w.time < 0.5:
        w.step()
        for scan in s.sample(lambda rid: False).scans:
            if scan.robot_id == "r2":
                tr.on_scan(scan, (np.array(w.robot_pose("r2")), np.eye(3) * 1e-8))
        tr.step(w.time, np.array(w.robot_pose("r2")), None)
    (wreck,) = pusher.wrecks
    assert math.hypot(wreck.pose[0] - 2.3, wreck.pose[1] - 2.0) < 0.02, wreck
    assert wreck.length_m == pytest.approx(0.4) and wreck.width_m == pytest.approx(0.4)


def _look_task(**kw):
    return m.Task(stamp=0.0, seq=0, source="coordinator", robot_id="r1", goal_id="g1",
                  box_pose=m.Pose2D(x=3.0, y=3.0, theta=0.0),
                  target=m.Pose2D(x=6.0, y=3.0, theta=0.0), team=("r1",), look=True, **kw)


def test_a_look_task_looks_round_its_place_then_a_push_task_for_the_goal_replaces_it():
    from robots.look import Look, LookParams
    sc = scenario.load(scenario.DEFAULT_SCENARIO)
    kinds = describe(sc, "r1").boxes
    tr = TaskRunner("r1", kinds, 78.0, LookingPusher, lambda: 0.01,
                    make_look=lambda: Look(LookParams(), 0.2, None))
    pose = np.array([4.3, 3.0, math.pi])  # on the east viewpoint, facing the place
    tr.on_task(_look_task(), 0.0)  # the ring taken from where it stands at its first step
    assert tr.phase == "look" and tr.active and not tr.tracking and tr.searches == 0
    assert tr.progress(0.0, 1, ready=True).phase == "look"
    assert tr.step(0.1, pose, None) is None and tr.searches == 1  # the behaviour searches
    tr.on_task(_look_task(), 2.0)  # the same look again (refreshed): it goes on
    assert tr.step(2.1, pose, None) is None and tr.searches == 1
    tr.on_task(_push_task(kinds[0], "m4", (3.0, 3.1), (6.0, 3.0), stamp=3.0), 3.0)
    assert tr.phase == "approach" and tr.look is None and tr.tracking and tr.searches == 0
    assert tr.step(3.1, pose, None) == STOP  # the pusher drives now


def test_a_look_that_cannot_be_made_fails_with_its_reason():
    sc = scenario.load(scenario.DEFAULT_SCENARIO)
    kinds = describe(sc, "r1").boxes
    tr = TaskRunner("r1", kinds, 78.0, LookingPusher, lambda: 0.01)
    tr.on_task(_look_task(), 0.0)
    assert (tr.phase, tr.reason) == ("failed", "this robot cannot look for a box")
    assert tr.step(0.1, np.zeros(3), None) is None  # the behaviour explores meanwhile


def test_a_look_task_must_be_for_one_robot_and_no_box():
    with pytest.raises(m.FieldError, match="look"):
        _look_task(box_id="m1")
    with pytest.raises(m.FieldError, match="look"):
        m.Task(stamp=0.0, seq=0, source="c", robot_id="r1", look=True)
