"""Split-CI fusion: closed-form cases, heading wrap, and consistency when a robot's pose error is
shared by its observations (where averaging as if independent is overconfident)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from bench import synthetic
from bench.synthetic import SyntheticConfig, generate, score
from coordinator.association import GatedAssociator
from coordinator.core import Coordinator, assemble, measurements_from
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
from protocol import messages as msgs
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


# --- the split a robot gives: shared part and independent part --------------------------------

ROBOT, BOX = np.array([1.0, 1.0, 0.6]), np.array([4.0, 3.0, 0.7])
Z3 = np.zeros((3, 3))


def _observation(robot_est, P_robot, z, R, P_shared=None) -> msgs.BoxObservation:
    """What a localised robot sends: ``P_shared`` is the part of ``P_robot`` that persists."""
    box, P_box = F.compose_with_cov(robot_est, P_robot, z, R)
    S = np.zeros((0, 0))
    if P_shared is not None:
        J_a, _ = F.compose_jacobians(robot_est, z)
        S = F.symmetrize(J_a @ P_shared @ J_a.T)
    return msgs.BoxObservation(pose=msgs.PoseCov.from_arrays(box, P_box), shared_covariance=S,
                               relative=msgs.PoseCov.from_arrays(z, R),
                               robot_pose=msgs.PoseCov.from_arrays(robot_est, P_robot),
                               face="red")


def test_observation_split_given_takes_the_robots_word():
    P_r, R = np.diag([0.03**2, 0.03**2, 0.01**2]), np.diag([1e-4, 1e-4, 1e-5])
    P_s = np.diag([0.01**2, 0.01**2, 0.003**2])
    rel = F.relative(ROBOT, BOX)
    o = _observation(ROBOT, P_r, rel, R, P_s)
    (m,) = measurements_from(synthetic.batch("r1", 1.0, [o]))
    assert_allclose(m.estimate.shared["r1"], o.shared, atol=1e-15)
    assert_allclose(m.estimate.indep, o.pose.covariance - o.shared, atol=1e-15)
    assert_allclose(m.estimate.covariance, o.pose.covariance, atol=1e-15)
    # Not given: today's split, the whole robot pose part shared.
    (old,) = measurements_from(synthetic.batch("r1", 1.0, [_observation(ROBOT, P_r, rel, R)]))
    J_a, _ = F.compose_jacobians(ROBOT, rel)
    assert_allclose(old.estimate.shared["r1"], J_a @ P_r @ J_a.T, atol=1e-15)
    # Nothing shared: all independent, the floor still under the independent part.
    tiny = observation_estimate("r1", BOX, np.zeros((3, 3)), ROBOT, Z3, rel, Z3, shared_cov=Z3)
    assert_allclose(np.diag(tiny.indep), FusionConfig().min_var)
    assert_allclose(tiny.shared["r1"], Z3)


def _repeat(n: int, P_shared) -> np.ndarray:
    """The track's covariance after ``n`` identical observations of one box by one robot."""
    P_r, R = np.diag([0.03**2, 0.03**2, 0.01**2]), np.diag([1e-4, 1e-4, 1e-5])
    o = _observation(ROBOT, P_r, F.relative(ROBOT, BOX), R, P_shared)
    core = assemble(fusion=FusionConfig(q_xy_m2_s=0.0, q_theta_rad2_s=0.0))
    for k in range(n):
        core.process_batch(synthetic.batch("r1", 1.0 + k, [o], seq=k))
    (t,) = core.tracks.values()
    assert t.n_obs == n
    return t.covariance


def test_independent_errors_of_one_robot_shrink_like_one_over_n():
    P_r = np.diag([0.03**2, 0.03**2, 0.01**2])
    first = _repeat(1, Z3)
    for n in (2, 5, 20, 40):
        assert_allclose(_repeat(n, Z3), first / n, rtol=1e-9)  # nothing shared: Kalman
    # A small shared part stays; the rest averages away: D + I/n.
    P_s = np.diag([0.01**2, 0.01**2, 0.003**2])
    J_a, _ = F.compose_jacobians(ROBOT, F.relative(ROBOT, BOX))
    D = J_a @ P_s @ J_a.T
    for n in (5, 40):
        P = _repeat(n, P_s)
        assert np.linalg.eigvalsh(P - D).min() > -1e-12
        assert_allclose(np.diag(P), np.diag(D + (first - D) / n), rtol=0.05)
    # Everything shared (an old robot's message): the robot part never averages away.
    P40 = _repeat(40, None)
    D_all = J_a @ P_r @ J_a.T
    assert np.linalg.eigvalsh(P40 - D_all).min() > -1e-12
    assert np.trace(P40) > 0.9 * np.trace(first)


def _localised_trial(rng, fuser, mode, n_obs=8):
    """One robot standing at one place observes one box ``n_obs`` times; its pose error is a
    constant offset (shared) plus noise fresh at every observation (independent)."""
    P_s = np.diag([0.02**2, 0.02**2, 0.005**2])
    P_f = np.diag([0.03**2, 0.03**2, 0.01**2])
    R = np.diag([0.01**2, 0.01**2, 0.005**2])
    offset = rng.multivariate_normal(np.zeros(3), P_s)
    rel = F.relative(ROBOT, BOX)
    est = None
    for k in range(n_obs):
        robot = ROBOT + offset + rng.multivariate_normal(np.zeros(3), P_f)
        z = rel + rng.multivariate_normal(np.zeros(3), R)
        o = _observation(robot, P_s + P_f, z, R, P_s if mode == "split" else None)
        (m,) = measurements_from(synthetic.batch("r1", 1.0 + k, [o], seq=k))
        est = m.estimate if est is None else fuser.update(est, m.estimate)
    return F.mahalanobis2(F.pose_error(est.mean, BOX), est.covariance)


def test_consistency_of_a_localised_robot():
    n = 500
    lo, hi = nees_band(n)
    out = {}
    for name, fuser, mode in (("split", SplitCIFuser(), "split"),
                              ("all shared", SplitCIFuser(), "old"),
                              ("independent", IndependentFuser(), "split")):
        rng = np.random.default_rng(11)
        out[name] = np.mean([_localised_trial(rng, fuser, mode) for _ in range(n)])
    assert lo <= out["split"] <= hi, out
    assert out["all shared"] < lo, out  # today's split: safe, but far too conservative
    assert out["independent"] > 2 * hi, out  # the offset averaged away: overconfident
