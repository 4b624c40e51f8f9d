"""robots.pose_history: the robot's pose at a sensor stamp, interpolated between odometry
samples or extrapolated a little past the newest, with closed-form expectations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol.frames import wrap_angle
from robots.pose_history import PoseHistory, PoseSample, extrapolate, interpolate

P0 = np.diag([1e-4, 2e-4, 3e-4])


def arc_exact(pose, v, w, dt):
    """The pose after a constant body twist (v, w) for dt, integrated in closed form."""
    x, y, th = pose
    if abs(w * dt) < 1e-9:  # straight (the closed form below cancels catastrophically)
        return np.array([x + v * dt * math.cos(th), y + v * dt * math.sin(th), th])
    r = v / w
    return np.array([x + r * (math.sin(th + w * dt) - math.sin(th)),
                     y - r * (math.cos(th + w * dt) - math.cos(th)),
                     wrap_angle(th + w * dt)])


def arc_numeric(pose, v, w, dt, n=20000):
    x, y, th = pose
    h = dt / n
    for _ in range(n):
        x += v * h * math.cos(th + 0.5 * w * h)
        y += v * h * math.sin(th + 0.5 * w * h)
        th += w * h
    return np.array([x, y, wrap_angle(th)])


def assert_pose(a, b, tol=1e-12):
    a, b = np.asarray(a, float), np.asarray(b, float)
    np.testing.assert_allclose(a[:2], b[:2], atol=tol, rtol=0)
    assert abs(wrap_angle(a[2] - b[2])) <= tol, (a, b)


def assert_cov(P):
    np.testing.assert_allclose(P, P.T, atol=0, rtol=0)
    assert np.linalg.eigvalsh(P).min() >= -1e-15


def filled(n=11, dt=0.02, t0=1.0, horizon_s=3.0, **kw):
    """A history along a gentle arc, pose k at t0 + k dt."""
    h = PoseHistory(horizon_s=horizon_s, **kw)
    poses, covs, stamps = [], [], []
    pose = np.array([1.0, 2.0, 0.3])
    for k in range(n):
        t = t0 + k * dt
        P = P0 * (1 + k)
        h.add(t, pose, P, 0.4, 0.5)
        poses.append(pose.copy())
        covs.append(P)
        stamps.append(t)
        pose = arc_exact(pose, 0.4, 0.5, dt)
    return h, stamps, poses, covs


def test_empty_history_answers_none():
    h = PoseHistory()
    assert len(h) == 0
    assert h.at(0.0) is None and h.at(1.0) is None


def test_exact_at_every_sample_stamp():
    h, stamps, poses, covs = filled()
    assert len(h) == len(stamps)
    for t, p, P in zip(stamps, poses, covs):
        got = h.at(t)
        assert got is not None
        assert_pose(got[0], p, 1e-15)
        np.testing.assert_allclose(got[1], P, atol=1e-20, rtol=1e-15)


def test_newest_answer_is_a_copy():
    h, stamps, poses, _ = filled()
    pose, P = h.at(stamps[-1])
    pose[:] = 99.0
    P[:] = 99.0
    again = h.at(stamps[-1])
    assert_pose(again[0], poses[-1], 0)
    assert again[1][0, 0] != 99.0


def test_linear_interpolation_midway_in_x_y_and_P():
    h = PoseHistory()
    Pa, Pb = np.diag([1e-4, 1e-4, 1e-4]), np.array([[3e-4, 1e-5, 0], [1e-5, 5e-4, 2e-6],
                                                    [0, 2e-6, 7e-4]])
    h.add(1.00, [1.0, 2.0, 0.1], Pa)
    h.add(1.02, [1.2, 1.6, 0.3], Pb)
    pose, P = h.at(1.01)
    assert_pose(pose, [1.1, 1.8, 0.2], 1e-12)
    np.testing.assert_allclose(P, 0.5 * (Pa + Pb), rtol=1e-9, atol=1e-20)
    assert_cov(P)
    pose, P = h.at(1.015)  # three quarters of the way
    assert_pose(pose, [1.15, 1.7, 0.25], 1e-12)
    np.testing.assert_allclose(P, 0.25 * Pa + 0.75 * Pb, rtol=1e-9, atol=1e-20)


def test_heading_interpolates_across_the_wrap_along_the_shorter_arc():
    a, b = math.pi - 0.1, -math.pi + 0.1  # 0.2 rad apart through +-pi, not 2 pi - 0.2
    h = PoseHistory()
    h.add(0.0, [0, 0, a], P0)
    h.add(1.0, [0, 0, b], P0)
    for u in (0.0, 0.25, 0.5, 0.75, 1.0):
        th = h.at(u)[0][2]
        assert abs(wrap_angle(th - (a + 0.2 * u))) < 1e-12, (u, th)
        assert -math.pi < th <= math.pi
    # and the other way
    h = PoseHistory()
    h.add(0.0, [0, 0, b], P0)
    h.add(1.0, [0, 0, a], P0)
    assert abs(wrap_angle(h.at(0.25)[0][2] - (b - 0.05))) < 1e-12


def test_interpolate_function_clamps_and_handles_a_zero_span():
    a = PoseSample(1.0, np.array([0.0, 0.0, 0.0]), P0)
    b = PoseSample(2.0, np.array([1.0, 0.0, 1.0]), 2 * P0)
    assert_pose(interpolate(a, b, 0.0)[0], a.pose)
    assert_pose(interpolate(a, b, 5.0)[0], b.pose)
    same = PoseSample(1.0, np.array([9.0, 9.0, 0.0]), P0)
    pose, P = interpolate(a, same, 1.0)
    assert_pose(pose, a.pose)


@pytest.mark.parametrize("v, w", [(0.4, 0.0), (-0.3, 0.0), (0.0, 1.2), (0.0, -0.6),
                                  (0.5, 2.0), (0.3, -0.8), (0.2, 1e-12)])
@pytest.mark.parametrize("dt", [0.005, 0.02, 0.05])
def test_extrapolating_a_constant_twist_is_the_exact_arc(v, w, dt):
    start = np.array([1.0, -2.0, 3.0])  # near the +-pi wrap on purpose for the rotations
    s = PoseSample(10.0, start, P0, v, w)
    pose, _ = extrapolate(s, 10.0 + dt, 1.0, 7.0)
    assert_pose(pose, arc_exact(start, v, w, dt), 1e-12)
    assert_pose(pose, arc_numeric(start, v, w, dt), 1e-9)
    assert -math.pi < pose[2] <= math.pi


def test_history_extrapolates_past_the_newest_by_its_twist():
    h, stamps, poses, _ = filled(max_extrapolation_s=0.05)
    for dt in (0.001, 0.01, 0.03, 0.049):
        pose, P = h.at(stamps[-1] + dt)
        assert_pose(pose, arc_exact(poses[-1], 0.4, 0.5, dt), 1e-12)
        assert_cov(P)


def test_pure_rotation_and_straight_line_through_the_history():
    for v, w in ((0.0, 0.6), (0.3, 0.0)):
        h = PoseHistory()
        pose = np.array([0.5, 0.5, -3.0])
        for k in range(6):
            h.add(0.02 * k, pose, P0, v, w)
            last = pose
            pose = arc_exact(pose, v, w, 0.02)
        got = h.at(0.1 + 0.03)[0]
        assert_pose(got, arc_exact(last, v, w, 0.03), 1e-12)
        # and interpolation between samples is exact for these (linear in x, y or in theta)
        mid = h.at(0.05)[0]
        assert_pose(mid, arc_exact(np.array([0.5, 0.5, -3.0]), v, w, 0.05), 1e-12)


def test_covariance_grows_with_the_gap_and_stays_symmetric_psd():
    P = np.array([[4e-4, 1e-4, -5e-5], [1e-4, 3e-4, 2e-5], [-5e-5, 2e-5, 2e-4]])
    for v, w in ((0.0, 0.0), (0.0, 1.0), (0.4, 0.0), (0.5, -1.5)):
        s = PoseSample(0.0, np.array([1.0, 2.0, 0.7]), P, v, w)
        prev = P
        traces = [np.trace(P)]
        for dt in (0.005, 0.01, 0.02, 0.035, 0.05):
            _, Pt = extrapolate(s, dt, 1.0, 7.0)
            assert_cov(Pt)
            assert np.all(np.diag(Pt) >= np.diag(prev) - 1e-18), (v, w, dt)
            traces.append(np.trace(Pt))
            prev = Pt
        assert all(b > a for a, b in zip(traces, traces[1:])), (v, w, traces)


def test_covariance_growth_closed_form_without_translation():
    # v = 0: the Jacobian is the identity and the growth is exactly the acceleration term.
    s = PoseSample(0.0, np.array([0.0, 0.0, 0.0]), P0, 0.0, 0.6)
    for dt in (0.01, 0.04):
        _, P = extrapolate(s, dt, 1.0, 7.0)
        d_pos, d_th = 0.5 * 1.0 * dt**2, 0.5 * 7.0 * dt**2
        np.testing.assert_allclose(P - P0, np.diag([d_pos**2, d_pos**2, d_th**2]), rtol=1e-9,
                                   atol=1e-22)


def test_heading_uncertainty_spreads_across_the_track_when_moving():
    s = PoseSample(0.0, np.array([0.0, 0.0, 0.0]), np.diag([0.0, 0.0, 1e-2]), 0.5, 0.0)
    _, P = extrapolate(s, 0.04, 0.0, 0.0)
    ds = 0.5 * 0.04
    np.testing.assert_allclose(P, [[0, 0, 0], [0, ds**2 * 1e-2, ds * 1e-2], [0, ds * 1e-2, 1e-2]],
                               atol=1e-15)


def test_beyond_max_extrapolation_or_before_the_oldest_is_none():
    h, stamps, _, _ = filled(max_extrapolation_s=0.05)
    assert h.at(stamps[-1] + 0.04) is not None
    assert h.at(stamps[-1] + 0.06) is None
    assert h.at(stamps[-1] + 10.0) is None
    assert h.at(stamps[0]) is not None
    assert h.at(stamps[0] - 1e-9) is None
    assert h.at(stamps[0] - 1.0) is None
    h0 = PoseHistory(max_extrapolation_s=0.0)
    h0.add(1.0, [0, 0, 0], P0, 1.0, 0.0)
    assert h0.at(1.0) is not None and h0.at(1.0 + 1e-9) is None


def test_horizon_pruning_keeps_what_covers_the_horizon():
    h = PoseHistory(horizon_s=3.0)
    dt = 0.02
    for k in range(501):  # 10 s at 50 Hz
        h.add(k * dt, [k * 0.001, 0.0, 0.0], P0)
    newest = 500 * dt
    assert len(h) < 160  # pruned: about 3 s of 50 Hz, not 10 s
    oldest = h._stamps[0]
    assert oldest <= newest - 3.0 <= h._stamps[1]
    # So any stamp within the horizon is answered, by interpolation.
    got = h.at(newest - 3.0)
    assert got is not None
    assert_pose(got[0], [(newest - 3.0) / dt * 0.001, 0.0, 0.0], 1e-9)
    assert h.at(oldest - 0.001) is None


def test_sparse_samples_are_kept_to_cover_the_horizon():
    h = PoseHistory(horizon_s=1.0)
    h.add(0.0, [0.0, 0.0, 0.0], P0)
    h.add(10.0, [1.0, 0.0, 0.0], P0)
    assert len(h) == 2  # at least two kept, even far apart
    assert_pose(h.at(9.5)[0], [0.95, 0.0, 0.0])
    h.add(10.5, [1.1, 0.0, 0.0], P0)
    assert len(h) == 3  # 10.0 is within the horizon of 10.5: 0.0 still needed to cover 9.5
    assert h.at(9.5) is not None
    h.add(11.5, [1.2, 0.0, 0.0], P0)  # 10.0 covers the horizon (10.5): 0.0 can go
    assert list(h._stamps) == [10.0, 10.5, 11.5]
    assert h.at(9.9) is None
    h.add(12.0, [1.3, 0.0, 0.0], P0)  # 10.5 covers 11.0: 10.0 can go
    assert list(h._stamps) == [10.5, 11.5, 12.0]
    assert h.at(11.0) is not None and h.at(10.4) is None


def test_stamps_going_back_raise():
    h = PoseHistory()
    h.add(1.0, [0, 0, 0], P0)
    with pytest.raises(ValueError, match="before the newest"):
        h.add(0.99, [0, 0, 0], P0)
    assert len(h) == 1


def test_equal_stamp_replaces():
    h = PoseHistory()
    h.add(1.0, [0, 0, 0], P0)
    h.add(2.0, [1, 0, 0], P0, 0.5, 0.0)
    h.add(2.0, [2, 0, 0], 2 * P0, 0.0, 0.3)
    assert len(h) == 2
    pose, P = h.at(2.0)
    assert_pose(pose, [2, 0, 0])
    np.testing.assert_allclose(P, 2 * P0)
    assert_pose(h.at(1.5)[0], [1.0, 0, 0])
    assert_pose(h.at(2.01)[0], [2, 0, 0.003], 1e-12)  # the replacing sample's twist


def test_clear():
    h, stamps, _, _ = filled()
    h.clear()
    assert len(h) == 0 and h.at(stamps[-1]) is None
    h.add(0.0, [0, 0, 0], P0)  # stamps may start again after a clear
    assert len(h) == 1


def test_inputs_are_copied():
    h = PoseHistory()
    pose, P = np.array([1.0, 2.0, 0.0]), P0.copy()
    h.add(0.0, pose, P)
    pose[:] = 0.0
    P[:] = 0.0
    got = h.at(0.0)
    assert_pose(got[0], [1.0, 2.0, 0.0])
    np.testing.assert_allclose(got[1], P0)
