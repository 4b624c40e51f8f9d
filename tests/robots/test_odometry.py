"""Odometry: closed-form straight lines and arcs, Jacobians, covariance against Monte Carlo."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from robots.odometry import (
    OdometryParams,
    odometry_jacobians,
    odometry_step,
    paper_midpoint_step,
    tick_deltas,
    ticks_to_distances,
)

D = 0.4


def run(pose, steps, ds_l, ds_r, params):
    P = np.zeros((3, 3))
    for _ in range(steps):
        pose, P = odometry_step(pose, P, ds_l, ds_r, params)
    return pose, P


def test_ticks_to_distances():
    ds_l, ds_r = ticks_to_distances(1024, -2048, ticks_per_rev=2048, wheel_radius_m=0.05)
    assert_allclose([ds_l, ds_r], [math.pi * 0.05, -2 * math.pi * 0.05])
    assert tick_deltas(None, 10, 20) == (0, 0)
    assert tick_deltas((10, 20), 15, 18) == (5, -2)
    with pytest.raises(ValueError, match="ticks_per_rev"):
        ticks_to_distances(1, 1, 0, 0.05)


@pytest.mark.parametrize("exact", [True, False])
def test_straight_line(exact):
    p = OdometryParams(D, exact_arc=exact)
    pose, _ = run([1.0, -2.0, 0.3], 10, 0.1, 0.1, p)
    assert_allclose(pose, [1.0 + math.cos(0.3), -2.0 + math.sin(0.3), 0.3], atol=1e-12)


def test_turn_on_the_spot():
    pose, _ = run([0.5, 0.5, 0.0], 4, -0.1 * math.pi / 2, 0.1 * math.pi / 2, OdometryParams(0.2))
    # each step turns (0.1 pi) / 0.2 = pi/2 rad: four steps make a full turn
    assert_allclose(pose, [0.5, 0.5, 0.0], atol=1e-12)


def arc_truth(R, phi):
    """Start at the origin heading +x, turn left on a circle of radius R by angle phi."""
    wrapped = math.atan2(math.sin(phi), math.cos(phi))
    return np.array([R * math.sin(phi), R * (1 - math.cos(phi)), wrapped])


def test_exact_arc_is_exact_for_any_step():
    ds_l, ds_r = 0.3, 0.5
    R = D / 2 * (ds_r + ds_l) / (ds_r - ds_l)
    dphi = (ds_r - ds_l) / D
    for steps in (1, 3, 7):
        pose, _ = run([0, 0, 0], steps, ds_l, ds_r, OdometryParams(D))
        assert_allclose(pose, arc_truth(R, steps * dphi), atol=1e-12)


def test_midpoint_converges_to_the_arc_and_matches_paper():
    R, phi = 2.0, math.pi / 2
    errs = []
    for steps in (4, 8, 16):
        dphi = phi / steps
        ds_r, ds_l = (R + D / 2) * dphi, (R - D / 2) * dphi
        pose, _ = run([0, 0, 0], steps, ds_l, ds_r, OdometryParams(D, exact_arc=False))
        errs.append(np.linalg.norm(pose[:2] - arc_truth(R, phi)[:2]))
        q = np.zeros(3)
        for _ in range(steps):
            q = paper_midpoint_step(q, ds_l, ds_r, D)
        assert_allclose(pose, q, atol=1e-12)
    assert errs[0] > 0 and errs[1] < errs[0] / 3.5 and errs[2] < errs[1] / 3.5  # second order


@pytest.mark.parametrize("exact", [True, False])
@pytest.mark.parametrize("ds", [(0.1, 0.12), (0.2, -0.05), (0.07, 0.07), (1e-6, 2e-6)])
def test_jacobians_match_finite_differences(exact, ds):
    params = OdometryParams(D, exact_arc=exact)
    pose = np.array([0.3, -0.2, 2.9])
    F_p, F_u = odometry_jacobians(pose, ds[0], ds[1], params)
    z = np.zeros((3, 3))
    h = 1e-7
    num_p = np.zeros((3, 3))
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        a = odometry_step(pose + e, z, *ds, params)[0]
        b = odometry_step(pose - e, z, *ds, params)[0]
        d = a - b
        d[2] = (d[2] + math.pi) % (2 * math.pi) - math.pi
        num_p[:, k] = d / (2 * h)
    num_u = np.zeros((3, 2))
    for k, (dl, dr) in enumerate(((0, h), (h, 0))):  # columns: ds_r, ds_l
        a = odometry_step(pose, z, ds[0] + dl, ds[1] + dr, params)[0]
        b = odometry_step(pose, z, ds[0] - dl, ds[1] - dr, params)[0]
        num_u[:, k] = (a - b) / (2 * h)
    assert_allclose(F_p, num_p, atol=1e-6)
    assert_allclose(F_u, num_u, atol=1e-6)


def test_covariance_matches_monte_carlo():
    rng = np.random.default_rng(4)
    k = 4e-4
    params = OdometryParams(D, k_left_m=k, k_right_m=k)
    steps, ds_l, ds_r = 40, 0.05, 0.06
    truth, P = run([0, 0, 0], steps, ds_l, ds_r, params)
    n = 2000
    noise_l = rng.normal(0, math.sqrt(k * ds_l), (n, steps))
    noise_r = rng.normal(0, math.sqrt(k * ds_r), (n, steps))
    ends = np.empty((n, 3))
    z = np.zeros((3, 3))
    for i in range(n):
        q = np.zeros(3)
        for j in range(steps):
            q = odometry_step(q, z, ds_l + noise_l[i, j], ds_r + noise_r[i, j], params)[0]
        ends[i] = q
    err = ends - truth
    S = np.cov(err.T)
    # first-order propagation: per-axis variances within 15 %, and the mean NEES ~ 3
    assert_allclose(np.diag(S), np.diag(P), rtol=0.15)
    nees = np.einsum("ij,jk,ik->i", err, np.linalg.inv(P), err)
    assert 2.8 < nees.mean() < 3.2
    assert P[0, 0] > 0 and P[2, 2] > 0


def test_bad_input_names_the_field():
    with pytest.raises(ValueError, match="ds_r"):
        odometry_step([0, 0, 0], np.zeros((3, 3)), 0.1, float("nan"), OdometryParams(D))
    with pytest.raises(ValueError, match="wheel_separation_m"):
        OdometryParams(0.0)
    with pytest.raises(ValueError, match="k_left_m"):
        OdometryParams(D, k_left_m=-1.0)


def test_against_the_world_encoder_model():
    """Drive an arc with the world's encoders (slip noise, tick quantisation): odometry from the
    ticks follows the true motion, within its own covariance."""
    from protocol.frames import pose_error
    from world_sim.sensors.encoders import EncoderSpec, EncoderState, body_twist, step_encoders

    spec = EncoderSpec(ticks_per_rev=2048, wheel_radius_m=0.05, wheel_separation_m=0.3,
                       slip_var_m2_per_m=1e-5)
    params = OdometryParams(spec.wheel_separation_m, k_left_m=spec.slip_var_m2_per_m,
                            k_right_m=spec.slip_var_m2_per_m)
    left, right, dt, steps = 0.2, 0.3, 0.02, 500  # rim speeds m/s, 50 Hz, 10 s
    v, w = body_twist(left, right, spec)
    R = v / w
    nees = []
    for seed in range(40):
        rng = np.random.default_rng(seed)
        state, prev = EncoderState(), (0, 0)
        pose, P = np.zeros(3), np.zeros((3, 3))
        for _ in range(steps):
            state = step_encoders(state, left * dt / spec.wheel_radius_m,
                                  right * dt / spec.wheel_radius_m, spec, rng)
            dl, dr = tick_deltas(prev, state.left_ticks, state.right_ticks)
            prev = (state.left_ticks, state.right_ticks)
            ds_l, ds_r = ticks_to_distances(dl, dr, spec.ticks_per_rev, spec.wheel_radius_m)
            pose, P = odometry_step(pose, P, ds_l, ds_r, params)
        phi = w * steps * dt
        truth = np.array([R * math.sin(phi), R * (1 - math.cos(phi)), phi])
        err = pose_error(pose, truth)
        assert np.hypot(err[0], err[1]) < 0.05  # 2.5 m of arc
        nees.append(err @ np.linalg.solve(P, err))
    # mean of 40 chi2(3) draws: 3 +- 0.39; tick quantisation does not accumulate (cumulative counts)
    assert 1.8 < np.mean(nees) < 4.4
