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
