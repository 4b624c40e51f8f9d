"""Laser model against analytic geometry (walls, box faces, robots), noise and determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from protocol.messages import Pose2D, Scan
from world_sim.scene import Box, Robot, Scene, Wall
from world_sim.sensors.laser import LaserSpec, simulate_scan, true_ranges

EXACT = LaserSpec(sigma_m=0.0)


def wall_at_x(d: float) -> Wall:
    return Wall((d, -20.0), (d, 20.0))


def test_sick_preset_geometry_matches_scan_message():
    spec = LaserSpec.sick_lms200()
    assert spec.n_beams == 361
    assert spec.angles[0] == pytest.approx(-math.pi / 2)
    assert spec.angles[180] == pytest.approx(0.0, abs=1e-12)
    assert spec.angles[-1] == pytest.approx(math.pi / 2)
    ranges = simulate_scan((0, 0, 0), Scene(walls=(wall_at_x(4.0),)), spec, np.random.default_rng(0))
    assert ranges.dtype == np.float32 and ranges.shape == (361,)
    scan = Scan(stamp=0.0, seq=0, source="world", robot_id="r1", frame_id="r1/laser",
                mount=Pose2D(x=0.1, y=0.0, theta=0.0), angle_min_rad=spec.angle_min_rad,
                angle_max_rad=spec.angle_max_rad, angle_increment_rad=spec.angle_increment_rad,
                range_min_m=spec.range_min_m, range_max_m=spec.range_max_m, ranges=ranges)
    assert_allclose(scan.angles, spec.angles)


def test_wall_ranges_are_d_over_cos_and_misses_read_max():
    spec = LaserSpec()
    r = simulate_scan((0.0, 0.0, 0.0), Scene(walls=(wall_at_x(4.0),)), spec,
                      np.random.default_rng(3))
    expect = 4.0 / np.cos(spec.angles)
    seen = np.abs(spec.angles) < math.acos(4.0 / 8.0) - 1e-3
    err = r[seen] - expect[seen]
    assert np.all(np.abs(err) < 5 * spec.sigma_m)
    assert abs(err.mean()) < 3 * spec.sigma_m / math.sqrt(seen.sum())
    assert 0.7 * spec.sigma_m < err.std() < 1.3 * spec.sigma_m
    assert np.all(r[~seen & (np.abs(spec.angles) > math.acos(0.5) + 1e-3)] == np.float32(8.0))


def test_pose_in_map_rotates_and_translates_the_scan():
    # laser at (1, 2) looking along +y; wall y = 5 is 3 m ahead
    wall = Wall((-20.0, 5.0), (20.0, 5.0))
    r = true_ranges((1.0, 2.0, math.pi / 2), Scene(walls=(wall,)), EXACT)
    assert_allclose(r[180], 3.0, atol=1e-9)
    a = EXACT.angles[200]
    assert_allclose(r[200], 3.0 / math.cos(a), atol=1e-9)


def test_box_face_at_known_distance():
    box = Box(pose=(3.0, 0.0, 0.0))  # its -x face is the plane x = 2.5, |y| <= 0.25
    r = true_ranges((0.0, 0.0, 0.0), Scene(boxes=(box,)), EXACT)
    a = EXACT.angles
    on_face = np.abs(2.5 * np.tan(a)) < 0.25 - 1e-6
    assert on_face.sum() == 23  # +-5.7 deg of face at 0.5 deg per beam
    assert_allclose(r[on_face], 2.5 / np.cos(a[on_face]), atol=1e-9)
    assert np.all(np.isinf(r[~on_face & (np.abs(2.5 * np.tan(a)) > 0.26)]))


def test_rotated_box_shows_two_faces_with_the_corner_nearest():
    box = Box(pose=(3.0, 0.0, math.pi / 4))
    r = true_ranges((0.0, 0.0, 0.0), Scene(boxes=(box,)), EXACT)
    near_corner = np.min(np.hypot(*(box.corners() - 0).T))
    assert r.min() == pytest.approx(near_corner, abs=0.02)  # within beam spacing at 2.6 m


def test_robot_occludes_and_own_robot_is_invisible():
    scene = Scene(walls=(wall_at_x(4.0),),
                  robots=(Robot((0.0, 0.0, 0.0), "me"), Robot((2.0, 0.0, 0.0), "other", 0.2)))
    r = true_ranges((0.1, 0.0, 0.0), scene, EXACT)  # laser inside robot 'me'
    assert r[180] == pytest.approx(1.7, abs=1e-9)  # front of 'other': 2.0 - 0.2 - 0.1
    assert r[0] == np.inf and r[360] == np.inf
    assert r[150] == pytest.approx(3.9 / math.cos(EXACT.angles[150]), abs=1e-9)


def test_bias_dropouts_and_mixed_pixels():
    scene = Scene(walls=(wall_at_x(3.0),))
    rng = np.random.default_rng(7)
    biased = simulate_scan((0, 0, 0), scene, LaserSpec(sigma_m=0.0, bias_m=0.05), rng)
    assert_allclose(biased[180], 3.05, atol=1e-6)
    drop = np.stack([simulate_scan((0, 0, 0), scene, LaserSpec(dropout_prob=0.2), rng)
                     for _ in range(20)])
    frac = (drop[:, 120:241] == np.float32(8.0)).mean()  # beams that hit the wall
    assert 0.15 < frac < 0.25
    # a box in front of a wall makes two depth edges; mixed pixels fall between the surfaces
    edge_scene = Scene(walls=(wall_at_x(6.0),), boxes=(Box(pose=(2.5, 0.0, 0.0)),))
    spec = LaserSpec(sigma_m=0.0, mixed_prob=1.0)
    clean = true_ranges((0, 0, 0), edge_scene, spec)
    mixed = simulate_scan((0, 0, 0), edge_scene, spec, rng)
    changed = np.flatnonzero(np.abs(mixed - np.minimum(clean, 8.0)) > 1e-4)
    assert 2 <= len(changed) <= 4
    assert np.all((mixed[changed] > 2.0 - 1e-3) & (mixed[changed] < 6.1))


def test_same_seed_same_scan():
    scene = Scene(walls=(wall_at_x(4.0),), boxes=(Box(pose=(2.0, 1.0, 0.3)),))
    spec = LaserSpec(mixed_prob=0.5, dropout_prob=0.05)
    a = simulate_scan((0, 0, 0.1), scene, spec, np.random.default_rng(42))
    b = simulate_scan((0, 0, 0.1), scene, spec, np.random.default_rng(42))
    c = simulate_scan((0, 0, 0.1), scene, spec, np.random.default_rng(43))
    assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_bad_spec_names_the_field():
    with pytest.raises(ValueError, match="range_max_m"):
        LaserSpec(range_max_m=0.0)
    with pytest.raises(ValueError, match="dropout_prob"):
        LaserSpec(dropout_prob=1.5)
