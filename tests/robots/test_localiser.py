"""Localisation against the floor plan: the plan's geometry, the scan matcher, the filter step
and the odometer's corrections at past stamps (robots/floor_plan.py, scan_match.py,
localiser.py, odometer.py)."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

from protocol import messages as m
from protocol.frames import pose_error
from robots.calibration import CalibrationPrior
from robots.config import Outline
from robots.floor_plan import FloorPlan
from robots.localiser import (Localiser, LocaliserParams, LocalisationState, fuse,
                             scan_measurement)
from robots.odometer import Odometer
from robots.odometry import OdometryParams
from robots.relocalise import GlobalSearch, ties
from robots.scan_match import ScanPoints, match

ROOM = (Outline(points=((0.0, 0.0), (10.0, 0.0), (10.0, 8.0), (0.0, 8.0))),
        Outline(points=((6.6, 4.6), (7.4, 4.6), (7.4, 5.4), (6.6, 5.4))),
        Outline(points=((2.0, 6.0), (3.0, 6.0), (2.5, 6.8))))
ANGLES = np.radians(np.arange(-90.0, 90.01, 0.5))
MOUNT = (0.1, 0.0, 0.0)


@pytest.fixture(scope="module")
def plan():
    return FloorPlan.from_outlines(ROOM)


def scan_at(plan, pose, rng, sigma=0.01, bias=0.0, occlude=None):
    """A simulated scan of ``plan`` from the base at ``pose`` (ranges, as a scanner reads)."""
    x, y, t = pose
    o = np.array([x + math.cos(t) * MOUNT[0], y + math.sin(t) * MOUNT[0]])
    d = np.column_stack([np.cos(ANGLES + t), np.sin(ANGLES + t)])
    r = plan.ray_ranges(o, d, 8.0) + rng.normal(0.0, sigma, len(ANGLES)) + bias
    if occlude is not None:
        r[occlude] = np.minimum(r[occlude], 0.8)  # something nearer than the walls
    return np.minimum(r, 8.0)


# --- the plan ---------------------------------------------------------------------------


def test_nearest_wall_and_ray_ranges(plan):
    near = plan.nearest(np.array([[1.0, 2.0], [5.0, 7.5], [7.0, 4.0]]))
    np.testing.assert_allclose(np.abs(near.distance), [1.0, 0.5, 0.6], atol=1e-12)
    r = plan.ray_ranges((5.0, 2.0), np.array([[1.0, 0.0], [0.0, -1.0], [-1.0, 0.0]]), 8.0)
    np.testing.assert_allclose(r, [5.0, 2.0, 5.0], atol=1e-12)
    # The pillar is in the way going up from (7, 1).
    assert plan.ray_ranges((7.0, 1.0), np.array([[0.0, 1.0]]), 8.0)[0] == pytest.approx(3.6)
    assert list(plan.inside(np.array([[1.0, 1.0], [7.0, 5.0], [11.0, 1.0]]))) == [True, False,
                                                                                   False]


def test_the_segment_index_agrees_with_comparing_every_segment():
    corners = [(0.0, 0.0), (20.0, 0.0), (20.0, 12.0), (0.0, 12.0)]
    posts = [Outline(points=((x, y), (x + 0.3, y), (x + 0.3, y + 0.3), (x, y + 0.3)))
             for x in np.arange(2.0, 18.0, 2.0) for y in (3.0, 8.0)]
    big = FloorPlan.from_outlines((Outline(points=tuple(corners)),) + tuple(posts))
    assert len(big) > 32  # so nearest() uses its index
    pts = np.random.default_rng(3).uniform(-0.5, 20.5, (5000, 2))
    a, b = big.nearest(pts), big.nearest_exact(pts)
    np.testing.assert_allclose(np.abs(a.distance), np.abs(b.distance), atol=0.03)
    assert np.mean(np.abs(np.abs(a.distance) - np.abs(b.distance)) < 1e-12) > 0.99


def test_beams_beside_a_depth_edge_are_left_out():
    r = np.full(10, 4.0)
    r[5:] = 2.0
    r[5] = 3.1  # a mixed return between the two surfaces
    pts = ScanPoints.from_scan(r, np.linspace(-0.5, 0.5, 10), MOUNT, 8.0)
    assert len(pts) == 7  # beams 4, 5, 6 straddle the edge; beam 5 is the mixed one
    assert 3.1 not in pts.ranges


# --- the matcher ------------------------------------------------------------------------


def test_match_finds_the_pose_and_its_covariance_is_honest(plan):
    rng = np.random.default_rng(1)
    z = []
    for _ in range(150):
        true = np.array([rng.uniform(1.0, 9.0), rng.uniform(1.0, 4.0), rng.uniform(-3, 3)])
        pts = ScanPoints.from_scan(scan_at(plan, true, rng), ANGLES, MOUNT, 8.0)
        prior = true + np.array([0.03, -0.02, 0.01])
        mt = match(plan, pts, prior, 0.0, 0.01)
        C = np.linalg.inv(mt.info[:3, :3])  # the offset known (0)
        if np.sqrt(np.diag(C))[:2].max() > 0.005:
            continue  # a view along one wall says little along it: nothing to check there
        est = mt.pose - C @ mt.grad[:3]
        z.append(pose_error(est, true) / np.sqrt(np.diag(C)))
        assert np.hypot(*(est - true)[:2]) < 0.01
    assert len(z) > 100
    rms = np.sqrt(np.mean(np.square(z), axis=0))
    assert np.all((rms > 0.8) & (rms < 1.25)), rms


def test_match_tolerates_half_the_beams_on_things_not_in_the_plan(plan):
    rng = np.random.default_rng(2)
    true = np.array([4.0, 3.0, 0.3])
    blocked = np.r_[20:110, 200:290]  # half the beams, on two sides, end on boxes and robots
    r = scan_at(plan, true, rng, occlude=blocked)
    mt = match(plan, ScanPoints.from_scan(r, ANGLES, MOUNT, 8.0), true + [0.05, 0.05, 0.02],
               0.0, 0.01)
    assert np.hypot(*(mt.pose - true)[:2]) < 0.01 and abs(mt.pose[2] - true[2]) < 0.003
    assert mt.see_through == 0 and 0.3 < mt.inlier_fraction < 0.7


def test_beams_through_walls_show_a_wrong_pose(plan):
    rng = np.random.default_rng(4)
    true = np.array([4.0, 3.0, 0.0])
    pts = ScanPoints.from_scan(scan_at(plan, true, rng), ANGLES, MOUNT, 8.0)
    right = match(plan, pts, true, 0.0, 0.01)
    wrong = match(plan, pts, true + [0.0, -1.5, 0.0], 0.0, 0.01)
    assert right.see_through == 0
    assert wrong.see_through > 0.1 * wrong.expected_walls


# --- the filter step --------------------------------------------------------------------


def test_fusing_a_scan_estimates_the_range_offset(plan):
    rng = np.random.default_rng(5)
    true = np.array([3.0, 2.0, 0.6])
    x = np.r_[true + [0.004, -0.003, 0.002], 0.0, 0.0, 0.0, 0.0]
    P = np.diag([0.01**2, 0.01**2, 0.01**2, 1e-6, 1e-6, 1e-6, 0.02**2])
    for _ in range(20):
        pts = ScanPoints.from_scan(scan_at(plan, true, rng, bias=0.015), ANGLES, MOUNT, 8.0)
        mt = match(plan, pts, x[:3], x[6], 0.01)
        L, nu = scan_measurement(mt, x)
        x, P, d2 = fuse(x, P, L, nu)
        assert d2 < 30
    assert x[6] == pytest.approx(0.015, abs=0.002)
    assert np.hypot(*(x[:2] - true[:2])) < 0.002
    assert math.sqrt(P[6, 6]) < 0.002


# --- the odometer's corrections ---------------------------------------------------------


def encoders(stamp, left, right, seq):
    return m.Encoders(stamp=stamp, seq=seq, source="world", robot_id="r1", left_ticks=left,
                      right_ticks=right, ticks_per_rev=1024, wheel_radius_m=0.05,
                      wheel_separation_m=0.3)


def odometer():
    return Odometer((1.0, 1.0, 0.0), (1e-3, 1e-3, 1e-3), OdometryParams(0.3, 1e-5, 1e-5),
                    CalibrationPrior(0.003, 0.02), 0.5, 0.05, Counter(), offset_sigma_m=0.01)


def test_a_stamp_inside_an_interval_splits_it_without_moving_the_robot():
    a, b = odometer(), odometer()
    for k in range(6):
        msg = encoders(0.02 * k, 60 * k, 70 * k, k)
        a.update(msg)
        b.update(msg)
    st, x, P = b.state_at(0.07)  # between 0.06 and 0.08
    assert st == pytest.approx(0.07)
    assert a.stamp == b.stamp
    np.testing.assert_allclose(b.x, a.x, atol=1e-12)  # constant twist: the arcs compose exactly
    mid = [b.at(0.06)[0], a.at(0.08)[0]]
    np.testing.assert_allclose(x[:3], b.at(0.07)[0], atol=1e-12)
    assert mid[0][0] < x[0] < mid[1][0]


def test_a_correction_at_a_past_stamp_moves_every_later_pose():
    o = odometer()
    for k in range(11):
        o.update(encoders(0.02 * k, 30 * k, 30 * k, k))
    before = o.pose.copy()
    st, x, P = o.state_at(0.1)
    x = x.copy()
    x[1] += 0.05  # the scan at 0.1 s says the robot is 5 cm further left
    o.correct(st, x, P * 0.5)
    np.testing.assert_allclose(o.pose, before + [0.0, 0.05, 0.0], atol=1e-9)
    np.testing.assert_allclose(o.at(0.16)[0][1], 1.05, atol=1e-9)
    assert o.at(0.08)[0][1] == pytest.approx(1.0)  # before the correction: unchanged


# --- lost and found ---------------------------------------------------------------------


def test_a_kidnapped_robot_is_lost_then_found(plan):
    rng = np.random.default_rng(6)
    o = odometer()
    o.update(encoders(0.0, 0, 0, 0))
    loc = Localiser(plan, 0.2, counters=Counter())
    true = np.array([8.5, 6.5, 2.5])  # far from where the odometer thinks it is (1, 1, 0)
    stamp, seq = 0.0, 1
    states = []
    for _ in range(60):
        stamp += 0.1
        o.update(encoders(stamp, 0, 0, seq))
        seq += 1
        pts = ScanPoints.from_scan(scan_at(plan, true, rng), ANGLES, MOUNT, 8.0)
        loc.update(o, pts, stamp, 0.01)
        states.append(loc.state)
        if loc.state is LocalisationState.TRACKING and LocalisationState.LOST in states:
            break
    assert LocalisationState.LOST in states
    assert states[-1] is LocalisationState.TRACKING
    assert np.hypot(*(o.pose[:2] - true[:2])) < 0.01
    assert len(states) <= 30  # found within 3 s of scans


def _stand_still(plan, loc, true, scans=20, seed=11, seen_from=None):
    """An odometer at (1, 1, 0), sure of it to 1 mm and 1 mrad, scanning from ``true`` (scan
    ``k`` from ``seen_from(k)`` if given): the states the localiser went through, and the
    odometer."""
    rng = np.random.default_rng(seed)
    o = odometer()
    o.update(encoders(0.0, 0, 0, 0))
    states = []
    for k in range(1, scans + 1):
        o.update(encoders(0.1 * k, 0, 0, k))
        at = true if seen_from is None else seen_from(k)
        pts = ScanPoints.from_scan(scan_at(plan, at, rng), ANGLES, MOUNT, 8.0)
        loc.update(o, pts, 0.1 * k, 0.01)
        states.append(loc.state)
    return states, o


def test_a_prediction_surer_than_it_should_be_by_a_centimetre_is_widened_not_lost(plan):
    # 1.5 cm and 0.7 deg off, with a covariance of 1 mm and 0.06 deg: every scan is
    # inconsistent with it, but no collision moves a robot so little (a wheel slipping as it
    # docks on a box does): the covariance is widened and the scan fused.
    true = np.array([1.012, 0.991, 0.012])
    loc = Localiser(plan, 0.2, counters=Counter())
    states, o = _stand_still(plan, loc, true)
    assert set(states) == {LocalisationState.TRACKING}
    assert loc.counters["scans_widened"] >= 1
    assert loc.counters["scans_inconsistent"] == 0
    e = pose_error(o.pose, true)
    assert math.hypot(e[0], e[1]) < 0.003 and abs(e[2]) < math.radians(0.1)
    # The same robot with the rule off is taken for lost.
    strict = Localiser(plan, 0.2, LocaliserParams(near_m=0.0, near_rad=0.0), Counter())
    assert LocalisationState.LOST in _stand_still(plan, strict, true)[0]


def test_one_match_near_the_prediction_alone_is_left_out(plan):
    # The default world, r1 at 16.8 s: one scan's match 1.8 cm off a pose right to 3 mm (beams
    # on something not in the plan), the scans before and after it consistent. Fused widened,
    # it put the pose 2.1 cm off for 2 s; one near scan alone is left out, and not lost.
    true = np.array([1.0, 1.0, 0.0])
    biased = np.array([1.018, 0.998, -0.002])

    def seen_from(k):
        return biased if k == 10 else true

    loc = Localiser(plan, 0.2, counters=Counter())
    states, o = _stand_still(plan, loc, true, seen_from=seen_from, scans=11)
    assert set(states) == {LocalisationState.TRACKING}
    assert loc.counters["scans_near_held"] == 1 and loc.counters["scans_widened"] == 0
    assert np.hypot(*(o.pose[:2] - true[:2])) < 0.003
    # Widened at the first near scan, as before, the pose follows the biased match.
    eager = Localiser(plan, 0.2, LocaliserParams(near_scans=1), Counter())
    _, o = _stand_still(plan, eager, true, seen_from=seen_from, scans=10)
    assert eager.counters["scans_widened"] == 1
    assert np.hypot(*(o.pose[:2] - true[:2])) > 0.01


def test_a_prediction_ten_centimetres_off_is_still_lost(plan):
    true = np.array([1.10, 1.0, 0.0])
    loc = Localiser(plan, 0.2, counters=Counter())
    states, _ = _stand_still(plan, loc, true, scans=5)
    assert LocalisationState.LOST in states
    assert loc.counters["scans_widened"] == 0


def test_a_symmetric_room_is_reported_ambiguous():
    room = FloorPlan.from_outlines(ROOM[:1])  # the bare rectangle: two poses fit any scan
    rng = np.random.default_rng(7)
    s = GlobalSearch(room, 0.2)
    true = np.array([3.0, 2.5, 0.4])
    s.start(ScanPoints.from_scan(scan_at(room, true, rng), ANGLES, MOUNT, 8.0), 0.0, 0.01)
    steps = 0
    while s.running:
        s.step()
        steps += 1
    assert steps <= 15  # a slice per scan: found in 1.5 s of scans
    tied = ties(s.candidates(), 0.85)
    assert len(tied) >= 2
    twin = np.array([10.0 - true[0], 8.0 - true[1], true[2] - math.pi])
    assert min(np.hypot(*(c.pose - true)[:2]) for c in tied) < 0.02
    assert min(np.hypot(*(c.pose - twin)[:2]) for c in tied) < 0.02


def test_a_robot_unsure_in_a_symmetric_room_takes_the_twin_its_odometry_allows():
    # Tracking in the bare rectangle, turning on the spot at 0.49 rad/s; five scans see
    # something that puts the robot 0.3 m off (a box it pushes, a stopped robot), so it is lost
    # and its first search, from such a scan, is ambiguous. Searched again 2 s later, the
    # robot has turned by a radian: the pose it was sure of, carried by the odometry, still
    # tells the true pose from its twin.
    room = FloorPlan.from_outlines(ROOM[:1])
    rng = np.random.default_rng(8)
    o = odometer()
    o.update(encoders(0.0, 0, 0, 0))
    loc = Localiser(room, 0.2, counters=Counter())
    w = 2.0 * 24 / 1024 * 2.0 * math.pi * 0.05 / 0.3 / 0.1  # 24 ticks a wheel per 0.1 s
    states = []
    for k in range(1, 121):
        stamp = 0.1 * k
        o.update(encoders(stamp, -24 * k, 24 * k, k))
        true = np.array([1.0, 1.0, w * stamp])
        seen = true + [0.3, 0.0, 0.0] if 10 <= k < 15 else true
        pts = ScanPoints.from_scan(scan_at(room, seen, rng), ANGLES, MOUNT, 8.0)
        loc.update(o, pts, stamp, 0.01)
        states.append(loc.state)
    assert LocalisationState.LOST in states and LocalisationState.AMBIGUOUS in states
    assert states[-1] is LocalisationState.TRACKING, Counter(states)
    err = pose_error(o.pose[:3], true)
    assert np.hypot(*err[:2]) < 0.02 and abs(err[2]) < 0.02, err


# --- in the robot -----------------------------------------------------------------------


def test_the_pose_does_not_depend_on_whether_scans_or_encoders_come_first():
    """A scan handled before the encoder sample that covers its stamp waits for it, so both
    orders give the same poses, to the bit."""
    from fleet.robot_config import describe
    from robots import label_calibration
    from robots.config import core_config
    from robots.core import RobotCore
    from world_sim.sampler import Sampler
    from world_sim.scenario import DEFAULT_SCENARIO, load
    from world_sim.world import World

    sc = load(DEFAULT_SCENARIO)
    world = World(sc)
    sampler = Sampler(world)
    desc = describe(sc, "r1")
    assert desc.floor_plan  # robot-config gives the robot the arena's walls
    det = label_calibration.load().detector(desc.label_colours)
    cores = [RobotCore(core_config(desc), det) for _ in range(2)]
    while world.time < 6.0:
        world.command("r1", 0.2, 0.3)  # a fixed arc: both cores see the same data
        world.step()
        s = sampler.sample(want_camera=lambda rid: False)
        enc = [x for x in s.encoders if x.robot_id == "r1"]
        scans = [x for x in s.scans if x.robot_id == "r1"]
        for e in enc:
            cores[0].on_encoders(e)
        for x in scans:
            cores[0].on_scan(x)
            cores[1].on_scan(x)
        for e in enc:
            cores[1].on_encoders(e)
    assert cores[0].counters["scans_fused"] > 50
    np.testing.assert_array_equal(cores[0].pose, cores[1].pose)
    np.testing.assert_array_equal(cores[0].P, cores[1].P)
    truth = np.array(world.robot_pose("r1"))
    assert np.hypot(*(cores[0].pose - truth)[:2]) < 0.005


def _container_sizes(obj, path="core", seen=None, out=None) -> dict[str, int]:
    """``len()`` of every list, dict, set and deque reachable from ``obj`` through the
    attributes of robots.* objects, by attribute path."""
    from collections import deque

    seen = set() if seen is None else seen
    out = {} if out is None else out
    if id(obj) in seen:
        return out
    seen.add(id(obj))
    for name, value in vars(obj).items():
        p = f"{path}.{name}"
        if isinstance(value, (list, dict, set, deque)):
            out[p] = len(value)
            items = value.values() if isinstance(value, dict) else value
            for i, v in enumerate(list(items)[:4]):  # what one entry holds, not every entry
                if type(v).__module__.startswith("robots.") and hasattr(v, "__dict__"):
                    _container_sizes(v, f"{p}[{i}]", seen, out)
        elif type(value).__module__.startswith("robots.") and hasattr(value, "__dict__"):
            _container_sizes(value, p, seen, out)
    return out


def test_a_localising_robot_keeps_nothing_that_grows_with_sim_time():
    """Driven for twice its longest history (the pose history's 3 s), a core that localises
    every scan holds no more entries in any container at 8 s than at 4 s (two of slack):
    nothing is kept per scan, encoder sample or stamp without a bound (a fleet runs for days).
    Only a benchmark's core times its localisation updates."""
    from collections import deque

    from fleet.robot_config import describe
    from robots import label_calibration
    from robots.config import core_config
    from robots.core import RobotCore
    from world_sim.sampler import Sampler
    from world_sim.scenario import DEFAULT_SCENARIO, load
    from world_sim.world import World

    sc = load(DEFAULT_SCENARIO)
    world = World(sc)
    sampler = Sampler(world)
    desc = describe(sc, "r1")
    det = label_calibration.load().detector(desc.label_colours)
    core, timed = RobotCore(core_config(desc), det), RobotCore(core_config(desc), det)
    timed.localise_times_s = deque(maxlen=5)  # what a benchmark asks for
    sizes = {}
    while world.time < 8.0:
        world.command("r1", 0.2, 0.3)
        world.step()
        s = sampler.sample(want_camera=lambda rid: False)
        for c in (core, timed):
            for e in (x for x in s.encoders if x.robot_id == "r1"):
                c.on_encoders(e)
            for x in (x for x in s.scans if x.robot_id == "r1"):
                c.on_scan(x)
        if not sizes and world.time >= 4.0:
            sizes = _container_sizes(core)
    assert core.counters["scans_fused"] > 50
    later = _container_sizes(core)
    grew = {k: (sizes.get(k, 0), n) for k, n in later.items() if n > sizes.get(k, 0) + 2}
    assert not grew, f"containers that grew with sim time (at 4 s, at 8 s): {grew}"
    assert core.localise_times_s is None
    assert len(timed.localise_times_s) == 5
