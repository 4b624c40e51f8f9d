"""World.teleport: a robot put elsewhere at rest, its encoders not counting the jump; refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from world_sim import scenario
from world_sim.sampler import Sampler
from world_sim.world import World, inside_polygon

WORLD = """
[arena]
width_m = 10.0
depth_m = 6.0
[[obstacles]]
points = [[6.0, 1.0], [7.0, 1.0], [7.0, 2.0], [6.0, 2.0]]
[[boxes]]
id = "b1"
pose = [4.0, 3.0, 0.0]
[[robots]]
id = "r1"
pose = [2.0, 3.0, 0.0]
[[robots]]
id = "r2"
pose = [8.0, 4.5, 0.0]
"""


def world() -> World:
    return World(scenario.loads(WORLD))


def drive(w: World, sampler: Sampler, seconds: float, left: float = 0.0, right: float = 0.0,
          ticks: list | None = None) -> None:
    """Step with a command every 0.1 s (none if both speeds are 0), sampling every step."""
    for i in range(round(seconds / w.step_s)):
        if (left or right) and i % 10 == 0:
            w.command("r1", left, right)
        w.step()
        for e in sampler.sample().encoders:
            if e.robot_id == "r1" and ticks is not None:
                ticks.append((e.left_ticks, e.right_ticks))


def test_teleport_moves_the_robot_at_rest_and_the_encoders_do_not_count_it():
    w = world()
    sampler = Sampler(w)
    drive(w, sampler, 1.0, 0.3, 0.2)  # moving and turning when it is picked up
    wheels = w.wheel_angles("r1")
    w.teleport("r1", (3.0, 1.0, 3.5))
    assert w.robot_pose("r1") == pytest.approx((3.0, 1.0, 3.5 - 2 * math.pi))
    assert w.wheel_angles("r1") == wheels
    assert w.wheel_speeds("r1") == (0.0, 0.0)
    body = w.robots["r1"].body
    assert tuple(body.velocity) == (0.0, 0.0) and body.angular_velocity == 0.0


def test_a_robot_at_rest_stays_where_it_was_put_and_its_ticks_do_not_change():
    w = world()
    sampler = Sampler(w)
    drive(w, sampler, 1.0, 0.3, 0.2)
    drive(w, sampler, 1.0)  # no command for the timeout: it brakes to a stop
    ticks: list = []
    drive(w, sampler, 0.1, ticks=ticks)
    wheels = w.wheel_angles("r1")
    w.teleport("r1", (3.0, 1.0, 3.5))
    drive(w, sampler, 1.0, ticks=ticks)
    np.testing.assert_allclose(w.robot_pose("r1")[:2], (3.0, 1.0), atol=1e-9)
    assert w.wheel_angles("r1") == wheels
    assert len(ticks) == 55 and len(set(ticks)) == 1


def test_after_a_teleport_the_robot_drives_from_its_new_pose():
    w = world()
    w.teleport("r1", (2.0, 1.0, math.pi / 2))
    drive(w, Sampler(w), 1.0, 0.3, 0.3)
    x, y, t = w.robot_pose("r1")
    assert abs(x - 2.0) < 1e-3 and y - 1.0 == pytest.approx(0.3 - 0.045, abs=0.01)
    assert t == pytest.approx(math.pi / 2, abs=1e-3)


def test_teleport_onto_its_own_footprint_is_allowed():
    w = world()
    w.teleport("r1", (2.05, 3.0, 0.0))
    assert w.robot_pose("r1")[0] == pytest.approx(2.05)


@pytest.mark.parametrize("robot,pose,words", [
    ("r9", (1.0, 1.0, 0.0), "no robot 'r9'"),
    ("r1", (float("nan"), 1.0, 0.0), "finite"),
    ("r1", (1.0, float("inf"), 0.0), "finite"),
    ("r1", (1.0, 1.0), "three numbers"),
    ("r1", "here", "three numbers"),
    ("r1", (11.0, 3.0, 0.0), "inside the arena"),
    ("r1", (0.1, 3.0, 0.0), "inside the arena"),
    ("r1", (6.5, 1.5, 0.0), "inside obstacles[0]"),
    ("r1", (5.8, 1.5, 0.0), "a wall or obstacle"),
    ("r1", (4.0, 3.0, 0.0), "box b1"),
    ("r1", (4.6, 3.0, 0.0), "box b1"),
    ("r1", (8.3, 4.5, 0.0), "robot r2"),
])
def test_refused_with_the_reason(robot, pose, words):
    w = world()
    before = w.robot_pose("r1")
    with pytest.raises(ValueError, match="teleport") as e:
        w.teleport(robot, pose)
    assert words in str(e.value)
    assert w.robot_pose("r1") == before


def test_blocker_and_inside_polygon():
    w = world()
    assert w.blocker(2.0, 1.0, 0.2) is None
    assert "robot r1" in w.blocker(2.1, 3.0, 0.2)
    assert w.blocker(2.1, 3.0, 0.2, ignore="r1") is None
    square = [(0, 0), (1, 0), (1, 1), (0, 1)]
    assert inside_polygon(0.5, 0.5, square) and not inside_polygon(1.5, 0.5, square)
    tri = [(2.0, 8.0), (3.0, 8.0), (2.5, 8.8)]
    assert inside_polygon(2.5, 8.3, tri) and not inside_polygon(2.1, 8.6, tri)
