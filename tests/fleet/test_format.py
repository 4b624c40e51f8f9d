"""The command-line views of messages (fleet/format.py): a robot pose's state and sigmas."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleet.format import pose_sigmas, robot_pose_cells, summary
from protocol import messages as m


def rotated(sx, sy, angle, s_th):
    c, s = math.cos(angle), math.sin(angle)
    R = np.array([[c, -s], [s, c]])
    P = np.zeros((3, 3))
    P[:2, :2] = R @ np.diag([sx ** 2, sy ** 2]) @ R.T
    P[2, 2] = s_th ** 2
    return P


def test_pose_sigma_is_along_the_most_uncertain_direction():
    s_xy, s_th = pose_sigmas(rotated(0.03, 0.01, math.radians(30), math.radians(2)))
    assert s_xy == pytest.approx(0.03) and s_th == pytest.approx(math.radians(2))
    assert pose_sigmas(np.zeros((3, 3))) == (0.0, 0.0)


def test_a_robot_pose_line_shows_its_state_and_sigmas():
    pose = m.PoseCov.from_arrays([1.0, -2.0, math.radians(90)],
                                 rotated(0.012, 0.005, 1.0, math.radians(0.5)))
    msg = m.RobotPose(stamp=2.0, seq=3, source="r1", robot_id="r1", pose=pose,
                      localisation="relocalising")
    cells = robot_pose_cells(msg)
    assert cells == ("x=   1.000 y=  -2.000 th=   90.0deg relocalising   "
                     "\u00b10.012 m \u00b10.50 deg")
    assert summary(msg).endswith(f"r1     {cells}")
    assert "dead_reckoning" in robot_pose_cells(msg.replace(localisation="dead_reckoning"))


def test_goal_lines_show_state_box_team_error_and_reason():
    st = m.GoalStatus(stamp=1.0, seq=2, source="coordinator", goal_id="g1", state="failed",
                      reason="no path", box_id="m3", robots=("r1", "r2"),
                      pose=m.Pose2D(x=1.0, y=2.0, theta=0.0), error_m=0.25,
                      heading_error_deg=12.5)
    line = summary(st)
    assert "g1" in line and "failed" in line and "box=m3" in line and "robots=r1,r2" in line
    assert "err=0.250 m 12.5 deg (no path)" in line
    goal = m.Goal(stamp=0.0, seq=1, source="cli", goal_id="g1", near=(3.0, 2.0),
                  pose=m.Pose2D(x=5.5, y=2.0, theta=math.radians(90)))
    assert "box near (3, 2) -> x=5.500 y=2.000 th=90.0 deg" in summary(goal)
    task = m.Task(stamp=0.0, seq=1, source="c", robot_id="r2", goal_id="g1", box_id="m3",
                  team=("r1", "r2"), slot=1, go=False)
    assert "g1 box=m3 slot 1 of r1,r2 go=False" in summary(task)
    assert "stand down" in summary(m.Task(stamp=0.0, seq=1, source="c", robot_id="r2"))
    prog = m.TaskProgress(stamp=0.0, seq=1, source="r1", robot_id="r1", goal_id="g1",
                          box_id="m3", phase="stalled", reason="too heavy")
    assert "stalled" in summary(prog) and "(too heavy)" in summary(prog)
