"""Physics: driving within limits, pushing a box that stops when released, walls that hold."""

from __future__ import annotations

import math

import numpy as np
import pytest

from world_sim import scenario
from world_sim.world import World, mean_radius

ONE_ROBOT = """
[arena]
width_m = 10.0
depth_m = 6.0
[[robots]]
id = "r1"
pose = [2.0, 3.0, 0.0]
"""

WITH_BOX = ONE_ROBOT + """
[[boxes]]
id = "b1"
pose = [4.0, 3.0, 1.5708]   # long side across the robot's path; the robot meets its -y face
"""


def run(w: World, seconds: float, left: float | None = None, right: float | None = None) -> None:
    for i in range(round(seconds / w.step_s)):
        if left is not None and i % 10 == 0:  # a command every 0.1 s keeps the robot going
            w.command("r1", left, right)
        w.step()


def test_straight_and_turn_follow_the_commands_within_limits():
    w = World(scenario.loads(ONE_ROBOT))
    run(w, 2.0, 0.3, 0.3)
    x, y, t = w.robot_pose("r1")
    ramp = 0.3 / 1.0  # s to reach 0.3 m/s at 1 m/s^2
    assert x - 2.0 == pytest.approx(0.3 * 2.0 - 0.3 * ramp / 2, abs=0.01)
    assert abs(y - 3.0) < 1e-6 and abs(t) < 1e-6
    w2 = World(scenario.loads(ONE_ROBOT))
    run(w2, 1.0, -0.15, 0.15)
    _, _, t = w2.robot_pose("r1")
    b = 0.3
    assert t == pytest.approx((0.3 / b) * (1.0 - 0.15 / 2), abs=0.02)  # ramp of 0.15 s
    w3 = World(scenario.loads(ONE_ROBOT))
    run(w3, 2.0, 5.0, 5.0)  # above the 0.5 m/s limit
    assert w3.wheel_speeds("r1") == (pytest.approx(0.5), pytest.approx(0.5))


def test_no_command_for_the_timeout_stops_the_robot():
    w = World(scenario.loads(ONE_ROBOT))
    w.command("r1", 0.4, 0.4)
    run(w, 0.49)
    assert w.wheel_speeds("r1")[0] == pytest.approx(0.4)
    run(w, 1.0)
    assert w.wheel_speeds("r1") == (0.0, 0.0)
    x0 = w.robot_pose("r1")[0]
    run(w, 1.0)
    assert w.robot_pose("r1")[0] == pytest.approx(x0, abs=1e-6)


def test_pushed_box_moves_and_stops_when_released():
    w = World(scenario.loads(WITH_BOX))
    b0 = w.box_pose("b1")
    run(w, 9.0, 0.3, 0.3)  # reach the box (1.55 m away, 5.3 s) and push it for 3.7 s
    bx = w.box_pose("b1")
    assert bx[0] - b0[0] > 0.8
    assert abs(bx[1] - b0[1]) < 0.1
    run(w, 1.0)  # released: timeout, the robot brakes and the box slides to a halt
    held = w.box_pose("b1")
    run(w, 2.0)
    after = w.box_pose("b1")
    assert after == pytest.approx(held, abs=1e-4)
    body = w.boxes["b1"]
    assert abs(body.velocity.x) < 1e-6 and abs(body.angular_velocity) < 1e-6


def test_a_box_shoved_alone_stops_within_the_coulomb_distance():
    w = World(scenario.loads(WITH_BOX))
    body = w.boxes["b1"]
    body.velocity = (1.0, 0.0)
    run(w, 1.0)
    mu_g = 0.5 * 9.81
    assert w.box_pose("b1")[0] - 4.0 == pytest.approx(1.0 / (2 * mu_g), rel=0.1)
    assert abs(body.velocity.x) < 1e-9


def test_robot_cannot_pass_through_a_wall():
    w = World(scenario.loads(ONE_ROBOT))
    run(w, 20.0, 0.5, 0.5)  # 10 m of commanded travel toward the x = 10 wall
    x, y, _ = w.robot_pose("r1")
    assert 9.7 < x <= 10.0 - 0.2 + 0.01
    run(w, 1.0)
    run(w, 5.0, -0.5, -0.5)  # it can still back away
    assert w.robot_pose("r1")[0] < 8.0


def test_umbmark_radius_error_bends_a_straight_run_and_wheels_count_the_commanded_turn():
    bent = ONE_ROBOT + "[robots.encoders]\nleft_radius_error = -0.01\nright_radius_error = 0.01\n"
    w = World(scenario.loads(bent))
    run(w, 3.0, 0.3, 0.3)
    _, _, t = w.robot_pose("r1")
    assert t > 0.01  # the larger right wheel turns the robot left
    left, right = w.wheel_angles("r1")
    assert left == pytest.approx(right) and left > 0


def test_mean_radius_of_a_square():
    assert mean_radius(1.0, 1.0, n=200) == pytest.approx(0.3826, abs=1e-3)
    assert math.isclose(mean_radius(2.0, 2.0), 2 * mean_radius(1.0, 1.0))


def test_scene_tracks_the_bodies():
    w = World(scenario.load(scenario.DEFAULT_SCENARIO))
    s = w.scene()
    assert [r.robot_id for r in s.robots] == ["r1", "r2", "r3"]
    assert [b.box_id for b in s.boxes] == ["b1", "b2", "b3", "b4"]
    assert np.allclose(s.boxes[0].pose, (3.0, 2.0, 0.0))
    assert len(s.walls) == 4
