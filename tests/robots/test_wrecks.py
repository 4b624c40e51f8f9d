"""Where a robot that left may stand (robots/wrecks.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robots.box_path import rect_signed_distance
from robots.wrecks import free_run, wreck_centres, wreck_rect

BOX = ((3.33, 2.0, 0.0), 1.0, 0.5)  # its -x face at x = 2.83
R, ROLL = 0.2, 0.2


@pytest.mark.parametrize("x, run", [(2.63, 0.0),    # flush with the face: no run at all
                                    (2.44, 0.19),   # kill seed 2: the box rolled on 0.19 m
                                    (2.20, 0.2)])   # far enough: the drive's whole run
def test_a_wreck_rolls_on_until_it_meets_the_box(x, run):
    assert free_run((x, 2.0, 0.0), *BOX, R, ROLL) == pytest.approx(run, abs=0.011)


def test_a_wreck_heading_away_from_the_box_rolls_its_whole_run():
    assert free_run((2.44, 2.0, math.pi), *BOX, R, ROLL) == pytest.approx(ROLL)
    assert free_run((2.44, 2.0, math.pi / 2), *BOX, R, ROLL) == pytest.approx(ROLL)


def test_the_wreck_rectangle_covers_the_disc_swept_and_stops_at_the_face():
    rect = wreck_rect((2.44, 2.0, 0.0), *BOX, R, ROLL)
    assert rect.width_m == pytest.approx(2 * R)
    assert rect.length_m == pytest.approx(2 * R + 0.19, abs=0.011)
    # from the back of the disc at its last pose to the face, no further
    back = rect.pose[0] - 0.5 * rect.length_m
    front = rect.pose[0] + 0.5 * rect.length_m
    assert back == pytest.approx(2.44 - R) and front == pytest.approx(2.83, abs=0.011)
    assert rect_signed_distance(np.array([[front - 0.015, 2.0]]), *BOX)[0] > 0.0


def test_where_the_wreck_centre_may_be_runs_every_10_cm_along_its_heading():
    pts = wreck_centres((1.0, 1.0, math.pi / 2), 0.2)
    assert pts == [pytest.approx((1.0, 1.0 + d)) for d in (0.0, 0.1, 0.2)]
