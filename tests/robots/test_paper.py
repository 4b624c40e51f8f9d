"""`boxpush paper` reproduces the 2008 worked example; the two-point geometry on its own."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from fleet.cli import main
from protocol.frames import compose
from robots.two_point import two_point_pose
from robots.paper import reproduce

EXAMPLE = ["paper", "--alpha", "82", "--beta", "99.5", "--d1", "2435", "--d2", "2968",
           "--robot", "1000,1500,-18"]


def test_the_published_numbers():
    res = reproduce(82, 99.5, 2435, 2968, (1000, 1500, -18))
    assert_allclose(res["A"], [338.9, 2411.3], atol=0.05)
    assert_allclose(res["B"], [-489.9, 2927.3], atol=0.05)
    assert round(res["AB_length"]) == 976
    # o' = [2901 mm, 69 mm, -31.9 deg]; the box at [3780 mm, 669 mm, -49.9 deg]
    for got, want in ((res["relative"], [2901, 69, -31.9]), (res["global"], [3780, 669, -49.9])):
        assert abs(got[0] - want[0]) < 0.5 and abs(got[1] - want[1]) < 0.5  # mm, rounded
        assert abs(got[2] - want[2]) < 0.05  # deg, to one decimal
    # T (19) = [[0.6441, 0.7649, 3780], [-0.7653, 0.6442, 669], [0, 0, 1]] (the paper rounds loosely)
    T = np.array(res["T"])
    assert_allclose(T[:2, :2], [[0.6441, 0.7649], [-0.7653, 0.6442]], atol=5e-4)
    assert_allclose(T[:2, 2], [3780, 669], atol=0.5)
    assert_allclose(T, np.array(res["T_double_prime"]) @ np.array(res["T_prime"]))


def test_rep103_is_the_same_measurement_in_metres_and_radians():
    res = reproduce(82, 99.5, 2435, 2968, (1000, 1500, -18))
    rel = res["relative_rep103"]
    # forward 2.9006 m, 68.5 mm to the right (y negative), long axis along AB: 58.1 deg
    assert_allclose(rel[:2], [2.9006, -0.0685], atol=1e-4)
    assert math.degrees(rel[2]) == pytest.approx(58.1, abs=0.05)
    assert_allclose(res["global_rep103"], compose(res["robot_rep103"], rel), atol=1e-12)
    # the same box either way: the centre lies where the paper's relative pose puts it, with
    # x forward and y = - (the paper's lateral coordinate)
    assert_allclose(rel[:2], [res["relative"][0] / 1000, -res["relative"][1] / 1000], atol=1e-9)


def test_command_line_json_and_table(capsys):
    assert main(EXAMPLE + ["--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    for key in ("relative", "global", "relative_rep103", "global_rep103", "T_prime",
                "T_double_prime", "T"):
        assert key in doc
    assert [round(v) for v in doc["relative"][:2]] == [2901, 69]
    assert [round(v) for v in doc["global"][:2]] == [3780, 669]
    assert main(EXAMPLE + ["--length", "1000", "--width", "500"]) == 0
    out = capsys.readouterr().out
    assert "[2901, 69, -31.9 deg]" in out and "[3780, 669, -49.9 deg]" in out


def test_bad_arguments_name_the_field(capsys):
    with pytest.raises(SystemExit):
        main(["paper", "--alpha", "82", "--beta", "99.5", "--d1", "-5", "--d2", "2968",
              "--robot", "1000,1500,-18"])
    assert "--d1: must be > 0" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(EXAMPLE[:-1] + ["1000,1500"])
    assert "--robot: expected x,y,theta" in capsys.readouterr().err


def test_two_point_geometry():
    # corners of a 1 x 0.5 box: the centre at the far circle intersection
    A, B = np.array([-0.5, 2.0]), np.array([0.5, 2.0])
    assert_allclose(two_point_pose(A, B, 1.0, 0.5), [0.0, 2.25, 0.0], atol=1e-12)
    # points farther apart than the diagonal: the circles do not meet, the midpoint is used
    assert_allclose(two_point_pose([0, 1], [0, 3], 1.0, 0.5)[:2], [0, 2], atol=1e-12)
    assert two_point_pose([1, 1], [1, 2], 1.0, 0.5)[2] == pytest.approx(math.pi / 2)
