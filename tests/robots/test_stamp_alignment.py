"""RobotCore composes every measurement with the pose the robot had at the sensor's stamp
(robots/pose_history.py), so scans and camera frames that arrive late, or out of order with the
encoders, give the same answers as prompt ones."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from fleet.inprocess import nearest_truth
from fleet.robot_config import describe
from protocol import messages as m
from protocol.frames import compose, mahalanobis2, pose_error, relative, wrap_angle
from protocol.stats import quantile
from robots import label_calibration
from robots.config import RobotConfig, core_config
from robots.core import RobotCore
from robots.box_model import BoxShape
from robots.laser_box import fit_box
from robots.localisation import box_in_map
from robots.odometry import OdometryParams
from robots.scan_outline import ScanView
from world_sim.pacing import DEFAULT_LAG_S, CommandQueue
from world_sim.sampler import Sampler
from world_sim.scenario import DEFAULT_SCENARIO, load, loads
from world_sim.world import World

TPR, R, D = 1024, 0.05, 0.3
OMEGA = 0.6  # rad/s, turning on the spot
WHEEL = OMEGA * D / 2  # rim speed of each wheel, m/s (left backwards, right forwards)
DT = 0.02  # 50 Hz encoders


@pytest.fixture(scope="module")
def detector():
    return label_calibration.load().detector(m.DEFAULT_FACE_COLOURS)


def make_core(detector, **kw) -> RobotCore:
    # Only encoders are fed here: a long sensor timeout keeps the robot from stopping for the
    # missing camera and laser (a stopped robot ignores camera frames).
    kw.setdefault("sensor_timeout_s", 100.0)
    cfg = RobotConfig(robot_id="r1", start_pose=(1.0, 2.0, 0.5),
                      odometry=OdometryParams(wheel_separation_m=D, k_left_m=1e-5, k_right_m=1e-5),
                      **kw)
    return RobotCore(cfg, detector)


def ticks(dist_m: float) -> int:
    return int(round(dist_m / (2 * math.pi * R) * TPR))


def enc(t: float, seq: int) -> m.Encoders:
    return m.Encoders(stamp=t, seq=seq, source="world", robot_id="r1",
                      left_ticks=ticks(-WHEEL * t), right_ticks=ticks(WHEEL * t),
                      ticks_per_rev=TPR, wheel_radius_m=R, wheel_separation_m=D)


def frame(t: float, seq: int) -> m.CameraFrame:
    img = np.full((240, 320, 3), 128, np.uint8)
    return m.CameraFrame(stamp=t, seq=seq, source="world", robot_id="r1", frame_id="r1/camera",
                         mount=m.Pose2D(x=0.12, y=0.0, theta=0.0), mount_height_m=0.35, width=320,
                         height=240, fx=277.1, fy=277.1, cx=160.0, cy=120.0, image=img)


def spin(detector, n: int, **kw):
    """A core fed ``n`` encoder samples of a turn on the spot; the pose right after each."""
    c = make_core(detector, **kw)
    after = []
    for k in range(1, n + 1):
        t = k * DT
        c.on_encoders(enc(t, k))
        after.append((t, c.pose.copy(), c.P.copy()))
    return c, after


# --- pose_at on hand-built encoders -------------------------------------------------------------


def test_turning_on_the_spot_is_what_the_odometry_sees(detector):
    c, after = spin(detector, 50)  # 1 s
    t, pose, _ = after[-1]
    np.testing.assert_allclose(pose[:2], [1.0, 2.0], atol=1e-9)  # on the spot
    per_tick = 2 * math.pi * R / TPR
    first, last = enc(DT, 1), enc(t, 50)  # the first sample is the baseline
    turned = ((last.right_ticks - first.right_ticks) - (last.left_ticks - first.left_ticks)) \
        * per_tick / D
    assert abs(wrap_angle(pose[2] - (0.5 + turned))) < 1e-9
    quantum = 2 * per_tick / D  # heading of one tick on each wheel
    assert abs(wrap_angle(pose[2] - (0.5 + OMEGA * (t - DT)))) < quantum
    # and the twist the history carries for extrapolation
    assert c.odometer.twist[0] == pytest.approx(0.0, abs=1e-12)
    assert c.odometer.twist[1] == pytest.approx(OMEGA, abs=quantum / DT)


def test_pose_at_a_sample_stamp_is_the_pose_right_after_it(detector):
    c, after = spin(detector, 100)
    for t, pose, P in after[-150:]:  # all within the 3 s horizon
        got = c.pose_at(t)
        assert got is not None
        np.testing.assert_array_equal(got[0], pose)
        np.testing.assert_allclose(got[1], P, rtol=1e-12, atol=1e-20)


@pytest.mark.parametrize("u", [0.1, 0.25, 0.5, 0.9])
def test_pose_between_two_samples_interpolates_the_poses_after_them(detector, u):
    c, after = spin(detector, 100)
    for i in (10, 40, 98):
        (ta, pa, Pa), (tb, pb, Pb) = after[i], after[i + 1]
        stamp = ta + u * (tb - ta)
        pose, P = c.pose_at(stamp)
        want_th = pa[2] + u * wrap_angle(pb[2] - pa[2])
        np.testing.assert_allclose(pose[:2], (1 - u) * pa[:2] + u * pb[:2], atol=1e-12)
        assert abs(wrap_angle(pose[2] - want_th)) < 1e-12
        np.testing.assert_allclose(P, (1 - u) * Pa + u * Pb, rtol=1e-9, atol=1e-18)
        # strictly between: the robot was turning
        assert min(pa[2], pb[2]) < pose[2] < max(pa[2], pb[2]) or abs(pb[2] - pa[2]) > math.pi


def test_pose_at_a_stamp_older_than_the_history_is_none(detector):
    c, after = spin(detector, 250)  # 5 s, horizon 3 s
    now = after[-1][0]
    assert c.pose_at(now - 2.9) is not None
    assert c.pose_at(now - 3.5) is None
    assert c.pose_at(after[0][0]) is None
    assert c.pose_at(now + 1.0) is None  # too far ahead to extrapolate


def test_late_camera_frame_uses_the_heading_when_it_was_taken(detector):
    c, after = spin(detector, 60)
    t_frame = after[50][0] + 0.01  # taken between samples 50 and 51, processed after 60
    c.on_camera(frame(t_frame, 1))
    assert c.counters["frames"] == 1
    want = c.pose_at(t_frame)[0][2]
    assert c._blob_theta == pytest.approx(want, abs=1e-12)
    assert abs(wrap_angle(c._blob_theta - c.pose[2])) > 0.1  # not the latest heading
    c.on_camera(frame(t_frame, 1))  # the same frame again: dropped as stale
    assert c.counters["dropped_stale"] == 1


def test_camera_frame_older_than_the_history_is_not_used(detector):
    # restart_jump_s raised so that the late frame is not taken for a world restart (which
    # would clear the history for another reason).
    c, after = spin(detector, 250, restart_jump_s=10.0)
    c.on_camera(frame(after[-1][0] - 3.5, 1))
    assert c.counters["frames_without_pose"] == 1
    assert c.counters["world_restarts"] == 0
    assert c._blob_theta is None
    c.on_camera(frame(after[-1][0] - 2.5, 2))  # late, but within the history: used
    assert c.counters["frames_without_pose"] == 1
    assert c._blob_theta == pytest.approx(c.pose_at(after[-1][0] - 2.5)[0][2], abs=1e-12)


# --- the closed loop with late scans and frames ------------------------------------------------


def run_world(delay_encoders: int, duration_s: float = 15.0, rid: str = "r1"):
    """The in-process loop (fleet/inprocess.py) for one robot; with ``delay_encoders`` > 0
    every Scan and CameraFrame reaches the core only after that many more encoder samples
    (so out of order with them). Returns the observation batches, the true robot pose per
    step, the core, the world, how many samples arrived behind the encoders, per batch the
    pose history's answer at its stamp and the latest pose when it was made, and per fitted
    scan (stamp, when MEASURE began)."""
    sc = load(DEFAULT_SCENARIO)
    world = World(sc)
    sampler = Sampler(world)
    commands = CommandQueue(DEFAULT_LAG_S, world.step_s)
    desc = describe(sc, rid)
    detector = label_calibration.load().detector(desc.label_colours)
    core = RobotCore(core_config(desc), detector)
    truth = {0: world.robot_pose(rid)}
    batches: list[m.BoxObservations] = []
    late: list[list] = []  # [encoder samples still to wait, message, handler]
    reordered = 0
    poses_used = []  # per batch: (pose_at(stamp), latest pose) when it was made
    fitted = []  # per scan fitted: (its stamp, when MEASURE began)

    def handle(msg, method):
        fits, since = core.counters["fits"], core.behaviour.since
        outs = getattr(core, method)(msg)
        if core.counters["fits"] > fits:
            fitted.append((msg.stamp, since))
        for out in outs:
            if isinstance(out, m.WheelCommand):
                commands.push(out.robot_id, out.stamp, out.seq, out.left_m_s, out.right_m_s,
                              world.time)
            elif isinstance(out, m.BoxObservations):
                batches.append(out)
                poses_used.append((core.pose_at(out.stamp), core.pose.copy()))

    while world.time < duration_s:
        for r, (left, right) in commands.due(world.time).items():
            world.command(r, left, right)
        world.step()
        truth[world.steps] = world.robot_pose(rid)
        s = sampler.sample(want_camera=lambda r: r == rid)
        for msg in s.encoders:
            if msg.robot_id != rid:
                continue
            handle(msg, "on_encoders")
            for item in late:
                item[0] -= 1
            for item in [i for i in late if i[0] <= 0]:
                late.remove(item)
                reordered += item[1].stamp < core.now
                handle(item[1], item[2])
        others = [(x, "on_scan") for x in s.scans if x.robot_id == rid]
        others += [(x, "on_camera") for x in s.frames if x.robot_id == rid]
        for msg, method in others:
            if delay_encoders:
                late.append([delay_encoders, msg, method])
            else:
                handle(msg, method)
    return batches, truth, core, world, reordered, poses_used, fitted


@pytest.fixture(scope="module")
def runs():
    return {0: run_world(0), 3: run_world(3)}


def robot_errors(batches, truth, step_s=0.01):
    out = []
    for b in batches:
        for o in b.observations:
            out.append(pose_error(o.robot_pose.as_array(), truth[round(b.stamp / step_s)]))
    return out


def test_delayed_run_really_is_delayed_and_still_observes(runs):
    prompt, delayed = runs[0], runs[3]
    assert delayed[4] > 200  # scans and frames did reach the core behind the encoders
    assert prompt[4] == 0
    assert delayed[2].counters["scans"] == prompt[2].counters["scans"] > 100
    assert len(prompt[0]) >= 2
    assert len(delayed[0]) >= 2
    assert delayed[2].counters["scans_without_pose"] == 0
    assert delayed[2].counters["frames_without_pose"] == 0


@pytest.mark.parametrize("delay", [0, 3])
def test_observations_carry_the_history_pose_at_the_scan_stamp(runs, delay):
    batches, poses_used = runs[delay][0], runs[delay][5]
    assert len(batches) == len(poses_used) >= 2
    for b, (at, latest) in zip(batches, poses_used):
        assert at is not None
        o = b.observations[0]
        np.testing.assert_allclose(o.robot_pose.as_array(), at[0], atol=1e-12)
        np.testing.assert_allclose(o.robot_pose.covariance, at[1], rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("delay", [0, 3])
def test_late_scans_taken_before_the_robot_settled_are_not_fitted(runs, delay):
    # Behaviour: MEASURE = stop, let the robot settle (settle_s), then fit the scans "from now
    # on". A scan that arrives late must be judged by when it was taken, not when it arrived.
    settle = runs[delay][2].behaviour.params.settle_s
    fitted = runs[delay][6]
    assert len(fitted) >= 3
    early = [(stamp, since) for stamp, since in fitted if stamp - since < settle - 1e-9]
    assert early == [], f"scans fitted before the robot settled: (stamp, MEASURE since) {early}"


def test_delayed_observations_use_the_true_pose_at_the_scan_stamp(runs):
    prompt_err = robot_errors(runs[0][0], runs[0][1])
    delayed_err = robot_errors(runs[3][0], runs[3][1])
    xy_bound = max(math.hypot(e[0], e[1]) for e in prompt_err) + 1e-3
    th_bound = max(abs(e[2]) for e in prompt_err) + 1e-3
    assert xy_bound < 0.01 and th_bound < 0.03  # the prompt run is accurate to begin with
    for e in delayed_err:
        assert math.hypot(e[0], e[1]) <= xy_bound, e
        assert abs(e[2]) <= th_bound, e


def test_same_box_same_answer_delayed_or_not(runs):
    gate = quantile(0.999, 3)

    def first_by_box(run):
        batches, world = run[0], run[3]
        out = {}
        for b in batches:
            for o in b.observations:
                tid, _ = nearest_truth(world, o.pose.as_array())
                out.setdefault(tid, (b.stamp, o))
        return out

    prompt, delayed = first_by_box(runs[0]), first_by_box(runs[3])
    shared = sorted(set(prompt) & set(delayed))
    assert len(shared) >= 2
    for tid in shared:
        (_, a), (_, b) = prompt[tid], delayed[tid]
        e = pose_error(b.pose.as_array(), a.pose.as_array())
        # Consistent within what each says of itself ...
        assert mahalanobis2(e, a.pose.covariance + b.pose.covariance) < gate, (tid, e)
    # ... and for the first box, seen from the start pose before the odometry of the two runs
    # can drift apart, within a few mm.
    first = min(shared, key=lambda t: prompt[t][0])
    (ta, a), (tb, b) = prompt[first], delayed[first]
    assert ta < 3.0 and tb < 3.0
    e = pose_error(b.pose.as_array(), a.pose.as_array())
    assert math.hypot(e[0], e[1]) < 0.005, e


def turning_cases(detector, slip_var: float | None, n_late: int, t_core: float = 0.3):
    """r1 of the default scenario turning on the spot at OMEGA; its core starts at ``t_core``
    (at the true pose, the wheels already at speed) and gets every scan ``n_late`` encoder
    samples late. ``slip_var``: the encoders' slip noise (None: the scenario's). Per scan:
    (scan, true pose at its stamp, latest pose and P, pose_at(stamp), how late)."""
    text = DEFAULT_SCENARIO.read_text()
    if slip_var is not None:
        text = text.replace("slip_var_m2_per_m = 1e-5", f"slip_var_m2_per_m = {slip_var!r}")
    sc = loads(text)
    world = World(sc)
    sampler = Sampler(world)
    rid = "r1"
    cfg = sc.robots[0]
    half = 0.5 * cfg.encoders.wheel_separation_m * OMEGA
    truth = {0: world.robot_pose(rid)}
    core = None
    scans: list[m.Scan] = []
    enc_stamps: list[float] = []
    cases = []
    while world.time < t_core + 1.2:
        world.command(rid, -half, half)
        world.step()
        truth[world.steps] = world.robot_pose(rid)
        s = sampler.sample(want_camera=lambda r: False)
        if core is None and world.time >= t_core and s.encoders:
            core = RobotCore(dataclasses.replace(core_config(describe(sc, rid)),
                                                 start_pose=world.robot_pose(rid)), detector)
        if core is None:
            continue
        for msg in s.encoders:
            if msg.robot_id == rid:
                core.on_encoders(msg)
                enc_stamps.append(msg.stamp)
        scans += [x for x in s.scans if x.robot_id == rid and x.stamp >= t_core + 0.1]
        for scan in list(scans):
            if sum(t > scan.stamp for t in enc_stamps) < n_late:
                continue  # processed once n_late encoder samples newer than it are in
            scans.remove(scan)
            k = round(scan.stamp / world.step_s)
            cases.append((scan, truth[k], core.pose.copy(), core.P.copy(),
                          core.pose_at(scan.stamp), core.now - scan.stamp))
    w_true = wrap_angle(truth[world.steps][2] - truth[world.steps - 100][2]) / (100 * world.step_s)
    assert w_true == pytest.approx(OMEGA, abs=0.01)  # it really turned at 0.6 rad/s
    return cases, np.array(world.box_pose("b1")), np.array(cfg.laser_mount, float)


def box_errors(cases, box, mount):
    """Per case: the box (b1) position error (m) against the truth composed with the pose at
    the scan's stamp and with the latest pose, from the fit of the scan; and the same from the
    true box in the laser frame (the pose alone)."""
    out = []
    z = np.zeros((3, 3))
    for scan, true_pose, latest, P_latest, at, lag in cases:
        assert at is not None
        pose_at, P_at = at
        rel_true = relative(compose(true_pose, mount), box)
        bearing = math.atan2(rel_true[1], rel_true[0])
        fit = fit_box(ScanView.from_scan(scan, 0.01), BoxShape(1.0, 0.5),
                      (bearing - 0.35, bearing + 0.35))
        assert fit is not None
        assert math.hypot(*pose_error(fit.pose, rel_true)[:2]) < 0.005  # a good fit
        g_at, _ = box_in_map(pose_at, P_at, mount, fit.pose, fit.covariance)
        g_latest, _ = box_in_map(latest, P_latest, mount, fit.pose, fit.covariance)
        x_at, _ = box_in_map(pose_at, z, mount, rel_true, z)
        x_latest, _ = box_in_map(latest, z, mount, rel_true, z)
        out.append(dict(lag=lag, fit_at=math.hypot(*(g_at[:2] - box[:2])),
                        fit_latest=math.hypot(*(g_latest[:2] - box[:2])),
                        exact_at=pose_error(x_at, box), exact_latest=pose_error(x_latest, box)))
    return out


@pytest.mark.parametrize("n_late, lag", [(3, 0.05), (4, 0.07)])
def test_latest_pose_would_be_wrong_while_turning(detector, n_late, lag):
    """A scan taken while the robot turns at 0.6 rad/s and processed ``lag`` s later (r1's
    laser runs one physics step after its encoders, so 3 encoder samples later is 0.05 s, and
    the scan's stamp lies between two samples): composed with the pose at its stamp the box is
    right; with the latest pose (what the core used to do) it is off by the turn times the
    range (~2.2 m). Slip-free encoders, so that the odometry's own drift does not blur the
    comparison (see the next test for the default slip)."""
    cases, box, mount = turning_cases(detector, 0.0, n_late)
    assert len(cases) >= 8
    for e in box_errors(cases, box, mount):
        assert e["lag"] == pytest.approx(lag, abs=1e-9)
        assert e["fit_at"] < 0.005
        assert e["fit_latest"] > 0.03 * lag / 0.05
        assert e["fit_latest"] >= 5.0 * e["fit_at"], e
        # The pose alone: the latest pose's heading is off by the turn during the lag.
        assert abs(e["exact_latest"][2]) == pytest.approx(OMEGA * lag, rel=0.1)
        assert abs(e["exact_at"][2]) < 0.1 * abs(e["exact_latest"][2])
        assert math.hypot(*e["exact_latest"][:2]) >= 5.0 * math.hypot(*e["exact_at"][:2])


def test_latest_pose_is_worse_with_slipping_wheels_too(detector):
    # With the scenario's slip noise the odometry drifts by a few mrad over the second of
    # turning, which the stamp-aligned answer keeps; the latest pose adds the 0.03 rad turn.
    cases, box, mount = turning_cases(detector, None, 3)
    errs = box_errors(cases, box, mount)
    assert len(errs) >= 8
    for e in errs:
        assert e["fit_at"] < 0.015
        assert e["fit_latest"] > e["fit_at"] + 0.03
        assert e["fit_latest"] >= 5.0 * e["fit_at"], e
