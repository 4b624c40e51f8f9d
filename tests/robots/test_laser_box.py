"""Laser box fit on scans from the world's laser model: accuracy against the Cramer-Rao bound,
covariance consistency, one or two faces, the face colour, outliers, mixed pixels, and no box."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from protocol.frames import compose, pose_error, relative
from robots.box_model import BoxShape, crlb, nearest_face, ray_cast_box
from robots.laser_box import fit_box
from robots.scan_outline import ScanView
from robots.two_point import paper_two_point
from world_sim.scene import Box, Scene, Wall, arena_walls
from world_sim.sensors.laser import LaserSpec, simulate_scan

SPEC = LaserSpec()
ANG = SPEC.angles
LASER = np.array([0.0, 0.0, 0.0])  # laser pose in map for most tests
SHAPE = BoxShape(length_m=1.0, width_m=0.5)  # the world's default box
WALLS = arena_walls(16.0, 16.0, origin=(-8.0, -8.0))  # far enough to be max range (8 m) mostly


def box_at(range_m, bearing, yaw, laser=LASER):
    """Map pose of a box at ``range_m`` and ``bearing`` from the laser, heading ``yaw`` in it."""
    rel = np.array([range_m * math.cos(bearing), range_m * math.sin(bearing), yaw])
    return compose(laser, rel)


def scan_of(box_pose, rng, spec=SPEC, walls=WALLS, laser=LASER, **box_kw):
    scene = Scene(walls=walls, boxes=(Box(pose=tuple(box_pose), **box_kw),))
    return simulate_scan(laser, scene, spec, rng).astype(float)


def view_of(r, sigma_r=0.01, range_max_m=SPEC.range_max_m, angles=ANG):
    return ScanView(r, angles, sigma_r=sigma_r, range_max_m=range_max_m)


def window(box_pose, laser=LASER, half=0.35):
    rel = relative(laser, box_pose)
    b = math.atan2(rel[1], rel[0])
    return (b - half, b + half)


def face_colour(box_pose, laser=LASER):
    """``(colour, bearing)`` of the visible face whose centre is nearest the laser: the label the
    camera would centre on, and its bearing in the laser frame."""
    return nearest_face(relative(laser, box_pose), SHAPE)


def fit_seen(r, box, colour=True, range_max_m=SPEC.range_max_m):
    """fit_box as the robot calls it: the window and the face colour from the camera."""
    c, b = face_colour(box)
    return fit_box(view_of(r, range_max_m=range_max_m), SHAPE, window(box), c if colour else None,
                   face_bearing_rad=b)


@pytest.mark.parametrize("range_m,bearing,yaw", [(1.5, 0.3, 0.6), (3.0, -0.2, 2.3), (4.5, 0.8, 0.3),
                                                 (6.0, -0.5, 0.4)])
def test_two_faces_reach_the_bound_with_consistent_covariance(range_m, bearing, yaw):
    rng = np.random.default_rng(7)
    box = box_at(range_m, bearing, yaw)
    truth = relative(LASER, box)
    colour = face_colour(box)[0]
    bound = crlb(truth, ANG, 0.01, SHAPE, SPEC.range_max_m)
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
        fit = fit_box(view_of(r), SHAPE, window(box), None)
        base = paper_two_point(view_of(r), SHAPE, window(box))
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
        fit_box(view_of(r), SHAPE, window(box), "purple")
    with pytest.raises(ValueError, match="window_rad"):
        fit_box(view_of(r), SHAPE, (0.3, -0.3))
    with pytest.raises(ValueError, match="window_rad"):
        paper_two_point(view_of(r), SHAPE, (0.3, math.nan))


def test_one_face_rests_on_the_face_ends_and_says_so():
    rng = np.random.default_rng(11)
    errs, nees, sds = [], [], []
    for _ in range(80):
        # face-on: only the blue (-x) face is visible; jitter the pose so the beam phase varies
        box = box_at(3.0 + rng.uniform(-0.05, 0.05), rng.uniform(-0.03, 0.03), rng.uniform(-0.05, 0.05))
        truth = relative(LASER, box)
        fit = fit_box(view_of(scan_of(box, rng)), SHAPE, window(box), "blue")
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
    bound = crlb(truth, ANG, 0.01, SHAPE)
    for _ in range(10):
        r = scan_of(box, rng, spec=spec, walls=wall)
        hits = np.flatnonzero(np.isfinite(ray_cast_box(truth, ANG, SHAPE)[0]))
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
    assert fit_box(view_of(empty), SHAPE, (-0.3, 0.3)) is None
    near_walls = arena_walls(6.0, 4.0, origin=(-3.0, -2.0))
    walls_only = simulate_scan(LASER, Scene(walls=near_walls), SPEC, rng).astype(float)
    assert fit_box(view_of(walls_only), SHAPE, (-0.3, 0.3)) is None
    nothing = np.full(len(ANG), SPEC.range_max_m)
    assert fit_box(view_of(nothing), SHAPE, (-0.3, 0.3)) is None
    assert paper_two_point(view_of(nothing), SHAPE, (-0.3, 0.3)) is None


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


def test_inliers_that_do_not_pin_the_box_down_give_no_fit():
    # A scan a docked pusher took (tests/robots/data/singular_box_fit.npz): from this seed the
    # chosen inliers leave the normal equations singular; that is no fit, not an error.
    d = np.load(Path(__file__).parent / "data" / "singular_box_fit.npz")
    view = ScanView(ranges=d["ranges"], angles=d["angles"], sigma_r=float(d["sigma_r"]),
                    range_min_m=float(d["range_min_m"]), range_max_m=float(d["range_max_m"]))
    window = (float(d["window"][0]), float(d["window"][1]))
    assert fit_box(view, BoxShape(length_m=1.0, width_m=0.5), window, None,
                   seed=d["seed"]) is None
