"""Split-CI fusion: closed-form cases, heading wrap, and consistency when a robot's pose error is
shared by its observations (where averaging as if independent is overconfident)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from bench.synthetic import SyntheticConfig, generate, score
from coordinator.association import GatedAssociator
from coordinator.core import Coordinator
from coordinator.fusion import (
    CovarianceIntersectionFuser,
    Estimate,
    FusionConfig,
    IndependentFuser,
    SplitCIFuser,
    observation_estimate,
    split_ci,
)
from coordinator.tracks import TrackManager
from protocol import frames as F
from protocol.stats import nees_band


def _est(mean, indep, **shared):
    return Estimate(np.array(mean, float), np.diag(indep), {k: np.diag(v) for k, v in shared.items()})


def test_independent_parts_give_the_kalman_update():
    a = _est([0, 0, 0], [0.04, 0.04, 0.01], r1=[0.01, 0.01, 0.001])
    b = _est([1, 0, 0], [0.05, 0.05, 0.01], r2=[0.0, 0.0, 0.0])
    fused = SplitCIFuser().update(a, b)
    Pa, Pb = a.covariance, b.covariance
    P = np.linalg.inv(np.linalg.inv(Pa) + np.linalg.inv(Pb))
    assert_allclose(fused.covariance, P, rtol=1e-12)
    assert_allclose(fused.mean, P @ np.linalg.solve(Pb, b.mean), atol=1e-12)
    assert set(fused.shared) == {"r1", "r2"}


def test_one_robots_shared_error_never_shrinks():
    """Fusing the same robot's observation many times: only the fit part averages away."""
    D, I = np.diag([0.01, 0.01, 0.001]), np.diag([0.0004, 0.0004, 0.0001])
    track = Estimate(np.zeros(3), I, {"r1": D})
    fuser = SplitCIFuser(FusionConfig(q_xy_m2_s=0.0, q_theta_rad2_s=0.0))
    for _ in range(50):
        track = fuser.update(track, Estimate(np.zeros(3), I, {"r1": D}))
    P = track.covariance
    assert np.linalg.eigvalsh(P - D).min() > -1e-12  # never below the shared part
    assert_allclose(np.diag(P), np.diag(D + I / 50), rtol=0.05)  # and close to the truth D + I/n
    naive = Estimate(np.zeros(3), I, {"r1": D})
    for _ in range(50):
        naive = IndependentFuser().update(naive, Estimate(np.zeros(3), I, {"r1": D}))
    assert np.diag(naive.covariance)[0] < 0.05 * D[0, 0]  # what counting it 50 times claims


def test_split_ci_bound_holds_for_any_correlation():
    """Cov of the fused error <= reported P for several true correlations of the shared parts."""
    rng = np.random.default_rng(1)
    D1, D2 = np.diag([0.02, 0.005, 0.001]), np.diag([0.006, 0.02, 0.002])
    I1, I2 = np.diag([0.001, 0.002, 0.0002]), np.diag([0.003, 0.001, 0.0001])
    a = Estimate(np.zeros(3), I1, {"r": D1})
    b = Estimate(np.zeros(3), I2, {"r": D2})
    fused, w = split_ci(a, b, correlated=["r"])
    K2 = fused.covariance @ np.linalg.inv(D2 / (1 - w) + I2)
    K1 = np.eye(3) - K2
    L1, L2 = np.linalg.cholesky(D1), np.linalg.cholesky(D2)
    for rho in (-1.0, -0.5, 0.0, 0.5, 1.0):
        n = 20000
        u = rng.standard_normal((n, 3))
        v = rho * u + math.sqrt(1 - rho**2) * rng.standard_normal((n, 3))
        e1 = u @ L1.T + rng.multivariate_normal(np.zeros(3), I1, n)
        e2 = v @ L2.T + rng.multivariate_normal(np.zeros(3), I2, n)
        e = e1 @ K1.T + e2 @ K2.T
        C = np.cov(e.T)
        assert np.linalg.eigvalsh(fused.covariance - C).min() > -0.03 * np.trace(C), rho


def test_heading_wraps_across_pi():
    a = _est([0, 0, math.pi - 0.01], [0.01, 0.01, 0.001])
    b = _est([0, 0, -math.pi + 0.03], [0.01, 0.01, 0.001])
    fused = SplitCIFuser().update(a, b)
    assert_allclose(abs(F.angle_diff(fused.mean[2], math.pi + 0.01)), 0.0, atol=1e-9)
    assert -math.pi < fused.mean[2] <= math.pi


def test_predict_adds_process_noise_on_sim_time():
    f = SplitCIFuser(FusionConfig(q_xy_m2_s=1e-3, q_theta_rad2_s=2e-3))
    e = _est([1, 2, 0.5], [0.01, 0.01, 0.001])
    assert_allclose(np.diag(f.predict(e, 10.0).covariance), [0.02, 0.02, 0.021])
    assert f.predict(e, -5.0) is e


def test_observation_split_keeps_the_reported_total():
    robot, P_r = np.array([1.0, 2.0, 0.3]), np.diag([0.01, 0.02, 0.003])
    rel, R = np.array([3.0, 0.5, 0.2]), np.diag([1e-4, 1e-4, 1e-5])
    box, P_box = F.compose_with_cov(robot, P_r, rel, R)
    est = observation_estimate("r1", box, P_box, robot, P_r, rel, R)
    assert_allclose(est.covariance, P_box, atol=1e-12)
    J_a, _ = F.compose_jacobians(robot, rel)
    assert_allclose(est.shared["r1"], J_a @ P_r @ J_a.T, atol=1e-12)
    # A robot that reports more than its parts: the excess is counted as shared (conservative).
    est2 = observation_estimate("r1", box, P_box + np.diag([0.05, 0.0, 0.0]), robot, P_r, rel, R)
    assert_allclose(est2.covariance, P_box + np.diag([0.05, 0.0, 0.0]), atol=1e-12)
    assert est2.shared["r1"][0, 0] == pytest.approx(est.shared["r1"][0, 0] + 0.05)


def test_invalid_config_names_the_field():
    with pytest.raises(ValueError, match="q_xy_m2_s"):
        FusionConfig(q_xy_m2_s=-1.0)


def _two_robots_trial(rng, fuser, n_scans=6, singles=True):
    """Two stationary robots each scan one box n_scans times: one pose error per robot, shared."""
    truth = np.array([4.0, 3.0, 0.7])
    est = None
    alone = []
    for rid, robot in (("r1", np.array([1.0, 1.0, 0.6])), ("r2", np.array([6.5, 5.0, -2.3]))):
        P_r = np.diag([0.03**2, 0.03**2, 0.02**2])
        err = rng.multivariate_normal(np.zeros(3), P_r)
        rel_true = F.relative(robot, truth)
        R = np.diag([0.01**2, 0.01**2, 0.005**2])
        own = None
        for _ in range(n_scans):
            z = rel_true + rng.multivariate_normal(np.zeros(3), R)
            box, P = F.compose_with_cov(robot + err, P_r, z, R)
            m = observation_estimate(rid, box, P, robot + err, P_r, z, R)
            est = m if est is None else fuser.update(est, m)
            if singles:
                own = m if own is None else fuser.update(own, m)
        alone.append(own)
    return truth, est, alone


def test_consistency_under_shared_robot_errors():
    n = 200
    band = nees_band(n)
    out = {}
    for fuser in (SplitCIFuser(), IndependentFuser(), CovarianceIntersectionFuser()):
        rng = np.random.default_rng(7)
        nees, se, se_single = [], [], []
        for _ in range(n):
            truth, est, alone = _two_robots_trial(rng, fuser, singles=fuser.name == "split-ci")
            e = F.pose_error(est.mean, truth)
            nees.append(F.mahalanobis2(e, est.covariance))
            se.append(e[0] ** 2 + e[1] ** 2)
            if alone[0] is not None:
                se_single.append(min(np.sum(F.pose_error(a.mean, truth)[:2] ** 2) for a in alone))
        out[fuser.name] = (np.mean(nees), math.sqrt(np.mean(se)),
                           math.sqrt(np.mean(se_single)) if se_single else math.nan)
    nees, rmse, rmse_single = out["split-ci"]
    assert band[0] <= nees <= band[1], out
    assert rmse < rmse_single  # two robots beat the better of the two alone
    assert out["independent"][0] > 2 * band[1]  # counting shared errors as independent: overconfident
    assert out["ci"][0] < nees  # plain CI is consistent but more conservative


def test_core_on_synthetic_fleet_beats_every_single_robot_and_stays_consistent():
    cfg = SyntheticConfig(n_robots=3, n_boxes=5, duration_s=90.0, p_wrong_face=0.02)
    nees, fused_se, single_se, naive = [], [], [], []
    for seed in range(6):
        scn = generate(cfg, np.random.default_rng(100 + seed))

        def run(fuser, only=None):
            c = Coordinator(GatedAssociator(), TrackManager(fuser))
            for b in scn.batches:
                if only is None or b.robot_id == only:
                    c.process_batch(b)
            return score(list(c.tracks.values()), scn.truth)

        s = run(SplitCIFuser())
        assert s.missed == 0 and s.extra == 0
        nees += list(s.nees)
        fused_se += list(s.pos_err_m**2)
        naive += list(run(IndependentFuser()).nees)
        for k in range(cfg.n_robots):
            single_se += list(run(SplitCIFuser(), f"r{k + 1}").pos_err_m ** 2)
    assert math.sqrt(np.mean(fused_se)) < math.sqrt(np.mean(single_se))
    # Loose on purpose: boxes of one run share robot errors, so 30 boxes are fewer samples.
    assert 1.5 < np.mean(nees) < 5.0
    assert np.mean(naive) > 2.0 * np.mean(nees)
