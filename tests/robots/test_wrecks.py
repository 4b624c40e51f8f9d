"""Where a robot that left may stand (robots/wrecks.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robots.box_path import rect_signed_distance
from robots.wrecks import free_run, sight, wreck_centres, wreck_rect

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


def arc(centre, radius, lo, hi, n, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    a = np.linspace(lo, hi, n)
    r = radius + noise * rng.standard_normal(n)
    return np.column_stack([centre[0] + r * np.cos(a), centre[1] + r * np.sin(a)])


def test_a_wreck_is_sighted_where_its_disc_is_not_where_it_was_last_heard():
    # Kill seed 15: r3 was last heard at (7.02, 5.69) and stood at (7.08, 5.80), turned 80 deg.
    pts = arc((7.08, 5.80), 0.2, math.pi / 2, 1.5 * math.pi, 30, noise=0.01)  # seen from -x
    c = sight(pts, (6.0, 5.8), (7.02, 5.69, 1.89), ROLL, R, 0.01)
    assert c is not None and math.hypot(c[0] - 7.08, c[1] - 5.80) < 0.01, c


def test_a_stretch_of_wall_or_face_is_no_wreck():
    wall = np.column_stack([np.full(30, 7.2), np.linspace(5.5, 5.9, 30)])
    wall += 0.01 * np.random.default_rng(1).standard_normal(wall.shape)
    assert sight(wall, (6.0, 5.7), (7.02, 5.69, 0.0), ROLL, R, 0.01) is None
    assert sight(wall[:5], (6.0, 5.7), (7.02, 5.69, 0.0), ROLL, R, 0.01) is None  # too few


def test_a_disc_beyond_where_the_wreck_could_have_rolled_is_not_it():
    pts = arc((7.6, 5.7), 0.2, math.pi / 2, 1.5 * math.pi, 30)
    assert sight(pts, (6.0, 5.7), (7.02, 5.69, 0.0), ROLL, R, 0.01) is None


def test_a_wall_behind_the_wreck_is_dropped_from_its_fit():
    disc = arc((3.0, 1.0), 0.2, 0.6 * math.pi, 1.4 * math.pi, 30, noise=0.005)
    wall = np.column_stack([np.full(12, 3.21), np.linspace(1.22, 1.42, 12)])
    c = sight(np.vstack([disc, wall]), (2.0, 1.0), (2.95, 1.0, 0.0), ROLL, R, 0.01)
    assert c is not None and math.hypot(c[0] - 3.0, c[1] - 1.0) < 0.01, c
