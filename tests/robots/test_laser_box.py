"""Laser box fit on scans from the world's laser model: accuracy against the Cramer-Rao bound,
covariance consistency, one or two faces, the face colour, outliers, mixed pixels, and no box."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from protocol.frames import compose, pose_error, relative
from robots.laser_box import (
    crlb,
    fisher_information,
    fit_box,
    nearest_face,
    paper_two_point,
    ray_cast_box,
    segment_scan,
    split_lines,
)
from world_sim.scene import Box, Scene, Wall, arena_walls
from world_sim.sensors.laser import LaserSpec, simulate_scan, true_ranges

SPEC = LaserSpec()
ANG = SPEC.angles
LASER = np.array([0.0, 0.0, 0.0])  # laser pose in map for most tests
WALLS = arena_walls(16.0, 16.0, origin=(-8.0, -8.0))  # far enough to be max range (8 m) mostly


def box_at(range_m, bearing, yaw, laser=LASER):
    """Map pose of a box at ``range_m`` and ``bearing`` from the laser, heading ``yaw`` in it."""
    rel = np.array([range_m * math.cos(bearing), range_m * math.sin(bearing), yaw])
    return compose(laser, rel)


def scan_of(box_pose, rng, spec=SPEC, walls=WALLS, laser=LASER, **box_kw):
    scene = Scene(walls=walls, boxes=(Box(pose=tuple(box_pose), **box_kw),))
    return simulate_scan(laser, scene, spec, rng).astype(float)


def window(box_pose, laser=LASER, half=0.35):
    rel = relative(laser, box_pose)
    b = math.atan2(rel[1], rel[0])
    return (b - half, b + half)


def face_colour(box_pose, laser=LASER):
    """``(colour, bearing)`` of the visible face whose centre is nearest the laser: the label the
    camera would centre on, and its bearing in the laser frame."""
    return nearest_face(relative(laser, box_pose))


def fit_seen(r, box, colour=True, **kw):
    """fit_box as the robot calls it: the window and the face colour from the camera."""
    c, b = face_colour(box)
    return fit_box(r, ANG, window(box), c if colour else None, face_bearing_rad=b,
                   range_max_m=kw.pop("range_max_m", SPEC.range_max_m), **kw)


def test_model_matches_the_world_ray_caster():
    box = box_at(3.0, 0.2, 0.7)
    scene = Scene(boxes=(Box(pose=tuple(box)),))
    world = true_ranges(LASER, scene, SPEC)
    ours, face = ray_cast_box(relative(LASER, box), ANG, 1.0, 0.5)
    hit = np.isfinite(world)
    assert hit.sum() > 20
    assert_allclose(ours[hit], world[hit], atol=1e-9)
    assert np.all(~np.isfinite(ours[~hit]))
    assert set(face[hit].tolist()) == {1, 2}  # +y and -x faces look at the laser


@pytest.mark.parametrize("range_m,bearing,yaw", [(1.5, 0.3, 0.6), (3.0, -0.2, 2.3), (4.5, 0.8, 0.3),
                                                 (6.0, -0.5, 0.4)])
def test_two_faces_reach_the_bound_with_consistent_covariance(range_m, bearing, yaw):
    rng = np.random.default_rng(7)
    box = box_at(range_m, bearing, yaw)
    truth = relative(LASER, box)
    colour = face_colour(box)[0]
    bound = crlb(truth, ANG, 0.01, 1.0, 0.5, SPEC.range_max_m)
    errs, nees, sds = [], [], []
    for _ in range(60):
        fit = fit_seen(scan_of(box, rng), box)
        assert fit is not None and fit.n_faces == 2 and fit.method == "rect-ml"
        assert fit.heading_resolved and fit.face == colour
        e = pose_error(fit.pose, truth)
        errs.append(e)
        nees.append(e @ np.linalg.solve(fit.covariance, e))
        sds.append(np.sqrt(np.diag(fit.covariance)))
    # the reported covariance is the bound at the estimate: close to the bound at the truth
    assert_allclose(np.median(sds, axis=0), np.sqrt(np.diag(bound)), rtol=0.15)
    errs = np.array(errs)
    rmse_pos = math.sqrt(np.mean(errs[:, 0] ** 2 + errs[:, 1] ** 2))
    rmse_th = math.sqrt(np.mean(errs[:, 2] ** 2))
    assert rmse_pos < 1.35 * math.sqrt(bound[0, 0] + bound[1, 1])  # 60 runs: +-9 % sampling
    assert rmse_th < 1.35 * math.sqrt(bound[2, 2])
    assert 2.0 < np.mean(nees) < 4.2


def test_much_better_than_the_paper_baseline_on_the_same_scans():
    rng = np.random.default_rng(3)
    box = box_at(3.0, 0.1, 0.5)
    truth = relative(LASER, box)
    ours, paper = [], []
    for _ in range(30):
        r = scan_of(box, rng)
        fit = fit_box(r, ANG, window(box), None, range_max_m=SPEC.range_max_m)
        base = paper_two_point(r, ANG, window(box), range_max_m=SPEC.range_max_m)
        assert base.method == "paper"
        ours.append(np.hypot(*(fit.pose[:2] - truth[:2])))
        paper.append(np.hypot(*(base.pose[:2] - truth[:2])))
    assert np.sqrt(np.mean(np.square(paper))) > 5 * np.sqrt(np.mean(np.square(ours)))


def test_colour_fixes_the_heading_over_the_full_circle():
    rng = np.random.default_rng(5)
    for yaw in (0.5, 0.5 + math.pi):  # the same outline, turned by pi
        box = box_at(3.0, 0.0, yaw)
        truth = relative(LASER, box)
        r = scan_of(box, rng)
        fit = fit_seen(r, box)
        assert abs(pose_error(fit.pose, truth)[2]) < math.radians(2)
        bare = fit_seen(r, box, colour=False)
        assert not bare.heading_resolved and bare.face == ""
        assert -math.pi / 2 < bare.pose[2] <= math.pi / 2
        assert abs(math.remainder(bare.pose[2] - truth[2], math.pi)) < math.radians(2)
        assert_allclose(bare.pose[:2], fit.pose[:2], atol=0.01)


def test_a_wrong_colour_name_is_a_clear_error():
    box = box_at(3.0, 0.0, 0.5)
    r = scan_of(box, np.random.default_rng(1))
    with pytest.raises(ValueError, match="face 'purple'"):
        fit_box(r, ANG, window(box), "purple")
    with pytest.raises(ValueError, match="angles"):
        fit_box(r, ANG[:-1], window(box))
    with pytest.raises(ValueError, match="sigma_r"):
        fit_box(r, ANG, window(box), sigma_r=0.0)
    with pytest.raises(ValueError, match="window_rad"):
        fit_box(r, ANG, (0.3, -0.3))


def test_one_face_rests_on_the_face_ends_and_says_so():
    rng = np.random.default_rng(11)
    errs, nees, sds = [], [], []
    for _ in range(80):
        # face-on: only the blue (-x) face is visible; jitter the pose so the beam phase varies
        box = box_at(3.0 + rng.uniform(-0.05, 0.05), rng.uniform(-0.03, 0.03), rng.uniform(-0.05, 0.05))
        truth = relative(LASER, box)
        fit = fit_box(scan_of(box, rng), ANG, window(box), "blue", range_max_m=SPEC.range_max_m)
        assert fit.n_faces == 1 and fit.faces_seen == (2,)
        e = pose_error(fit.pose, truth)
        errs.append(e)
        nees.append(e @ np.linalg.solve(fit.covariance, e))
        sds.append(np.sqrt(np.diag(fit.covariance)))
    sds = np.array(sds).mean(axis=0)
    gap = 3.0 * SPEC.angle_increment_rad  # beam spacing on the face, m
    # across the face (x here) the ranges fix the position; along it (y) only the two ends do,
    # each within one beam gap: sd ~ gap / sqrt(24) plus the heading's lever arm
    assert sds[1] > 2 * sds[0]
    assert gap / math.sqrt(24) * 0.9 < sds[1] < gap
    assert 2.0 < np.mean(nees) < 4.0
    assert np.sqrt(np.mean(np.array(errs)[:, 1] ** 2)) < 1.5 * sds[1]


def test_robust_to_mixed_pixels_and_outliers():
    rng = np.random.default_rng(2)
    box = box_at(3.0, 0.0, 0.4)
    truth = relative(LASER, box)
    wall = (Wall((3.9, -3.0), (3.9, 3.0)),)  # a wall just behind the box: small depth jumps
    spec = LaserSpec(mixed_prob=1.0, mixed_jump_m=0.2)
    bound = crlb(truth, ANG, 0.01, 1.0, 0.5)
    for _ in range(10):
        r = scan_of(box, rng, spec=spec, walls=wall)
        hits = np.flatnonzero(np.isfinite(ray_cast_box(truth, ANG, 1.0, 0.5)[0]))
        spikes = rng.choice(hits[3:-3], 3, replace=False)
        r[spikes] -= rng.uniform(0.2, 0.6, 3)  # dust, a reflection
        fit = fit_seen(r, box, range_max_m=spec.range_max_m)
        assert fit is not None and fit.n_faces == 2
        e = pose_error(fit.pose, truth)
        assert e @ np.linalg.solve(bound, e) < 20.0  # chi2(3) 99.9 % is 16.3
        assert fit.n_points <= len(hits) - 3


def test_no_box_in_the_window_gives_none():
    rng = np.random.default_rng(4)
    empty = simulate_scan(LASER, Scene(walls=WALLS), SPEC, rng).astype(float)
    assert fit_box(empty, ANG, (-0.3, 0.3), range_max_m=SPEC.range_max_m) is None
    near_walls = arena_walls(6.0, 4.0, origin=(-3.0, -2.0))
    walls_only = simulate_scan(LASER, Scene(walls=near_walls), SPEC, rng).astype(float)
    assert fit_box(walls_only, ANG, (-0.3, 0.3), range_max_m=SPEC.range_max_m) is None
    nothing = np.full(len(ANG), SPEC.range_max_m)
    assert fit_box(nothing, ANG, (-0.3, 0.3), range_max_m=SPEC.range_max_m) is None
    assert paper_two_point(nothing, ANG, (-0.3, 0.3), range_max_m=SPEC.range_max_m) is None


def test_the_box_is_picked_out_of_a_cluttered_scan():
    rng = np.random.default_rng(8)
    box = box_at(2.5, 0.4, 1.2)
    truth = relative(LASER, box)
    other = Box(pose=tuple(box_at(4.0, -0.4, 0.0)), box_id="other")
    scene = Scene(walls=arena_walls(9.0, 7.0, origin=(-2.0, -3.5)),
                  boxes=(Box(pose=tuple(box)), other))
    r = simulate_scan(LASER, scene, SPEC, rng).astype(float)
    fit = fit_seen(r, box)
    assert np.hypot(*(fit.pose[:2] - truth[:2])) < 0.01


def test_fisher_information_and_segmentation():
    truth = np.array([3.0, 0.0, 0.5])
    info, n, faces = fisher_information(truth, ANG, 0.01, 1.0, 0.5)
    assert n > 20 and faces == 2
    assert np.all(np.linalg.eigvalsh(info) > 0)
    # halving the noise halves the bound's standard deviations
    assert_allclose(np.sqrt(np.diag(crlb(truth, ANG, 0.005, 1.0, 0.5))),
                    0.5 * np.sqrt(np.diag(crlb(truth, ANG, 0.01, 1.0, 0.5))))
    face_on = np.array([3.0, 0.0, 0.0])
    assert fisher_information(face_on, ANG, 0.01, 1.0, 0.5)[2] == 1
    r = np.full(10, 8.0)
    r[2:5] = 2.0
    r[5:8] = 3.0
    assert segment_scan(r, np.linspace(-0.1, 0.1, 10), 0.01, 8.0) == [(2, 5), (5, 8)]
    px = np.r_[np.linspace(0, 1, 20), np.ones(10)]
    py = np.r_[np.zeros(20), np.linspace(0.05, 0.5, 10)]
    assert split_lines(px, py, 0.02) == [(0, 20), (20, 30)]


def test_nearest_face_closed_form():
    # Box 3 m ahead, turned so its -x (blue) face looks back at the laser.
    colour, bearing = nearest_face(np.array([3.0, 0.0, 0.0]))
    assert colour == "blue" and abs(bearing) < 1e-12
    colour, bearing = nearest_face(np.array([0.0, 2.0, 0.0]))  # to the left: its -y face
    assert colour == "yellow" and bearing == pytest.approx(math.pi / 2)
