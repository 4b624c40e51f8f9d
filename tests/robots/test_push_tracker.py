"""The pushed box as the pushing robot sees it (robots/push_tracker.py), in the pymunk world."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleet.robot_config import describe
from robots.push_tracker import PushTracker
from world_sim import scenario
from world_sim.sampler import Sampler
from world_sim.world import World


@pytest.fixture(scope="module")
def sc():
    return scenario.load(scenario.DEFAULT_SCENARIO)


def push_and_track(sc, prior_error, speed=0.15, seconds=3.0):
    """r1 pushes b1 (at (3, 2), heading 0) on its -x face; the tracker starts from the truth
    plus ``prior_error``; returns the (estimate - truth) errors per scan and the tracker."""
    w = World(sc)
    w.teleport("r1", (2.29, 2.0, 0.0))
    s = Sampler(w)
    tr = PushTracker(describe(sc, "r1").boxes[0], sigma_r=0.01)
    tr.reset(np.array(w.box_pose("b1")) + prior_error, np.diag([0.05, 0.05, 0.05]) ** 2, 0.0)
    errors = []
    while w.time < seconds:
        w.command("r1", speed, speed)
        w.step()
        for scan in s.sample(lambda rid: False).scans:
            if scan.robot_id != "r1":
                continue
            fitted = tr.scan(scan, (np.array(w.robot_pose("r1")), np.eye(3) * 1e-8))
            if fitted is not None:
                e = fitted.pose - np.array(w.box_pose("b1"))
                e[2] = math.remainder(e[2], 2 * math.pi)
                errors.append(e)
    return np.array(errors), tr


def test_a_box_in_contact_is_tracked_to_millimetres_while_it_moves(sc):
    errors, tr = push_and_track(sc, np.array([0.03, -0.04, math.radians(3)]))
    assert tr.fits >= 25  # nearly every scan of 3 s at 10 Hz
    late = errors[5:]
    assert np.abs(late[:, :2]).max() < 0.005
    assert np.degrees(np.abs(late[:, 2])).max() < 1.0


@pytest.mark.parametrize("off", [(0.0, 0.6, 0.0), (0.3, 0.0, 0.0), (0.0, 0.0, 0.6)])
def test_a_box_far_from_the_estimate_is_not_taken_for_it(sc, off):
    # The laser's box is not where the tracker believes: no fit is fused, the estimate stays.
    _, tr = push_and_track(sc, np.array(off), seconds=1.0)
    assert tr.fits == 0
    np.testing.assert_allclose(tr.pose, np.array([3.0, 2.0, 0.0]) + off, atol=1e-9)


def test_the_heading_branch_follows_the_estimate(sc):
    # A fit knows the heading modulo pi only: an estimate turned by 178 deg stays on its branch.
    errors, _ = push_and_track(sc, np.array([0.0, 0.0, math.radians(178)]), seconds=1.0)
    assert len(errors) and np.all(np.abs(np.abs(errors[:, 2]) - math.pi) < math.radians(5))


def test_an_observation_for_the_map_carries_the_kind_and_no_face(sc):
    w = World(sc)
    w.teleport("r1", (2.29, 2.0, 0.0))
    s = Sampler(w)
    kind = describe(sc, "r1").boxes[0]
    tr = PushTracker(kind, sigma_r=0.01)
    tr.reset(np.array(w.box_pose("b1")), np.diag([0.02, 0.02, 0.02]) ** 2, 0.0)
    fitted = None
    while fitted is None and w.time < 1.0:
        w.step()
        for scan in s.sample(lambda rid: False).scans:
            if scan.robot_id == "r1":
                fitted = tr.scan(scan, (np.array(w.robot_pose("r1")), np.eye(3) * 1e-6))
    assert fitted is not None
    o = fitted.observation
    assert o.face == "" and o.size.box_type == kind.name
    assert np.hypot(o.pose.x - 3.0, o.pose.y - 2.0) < 0.01
    assert np.all(np.linalg.eigvalsh(o.pose.covariance) > 0)


def test_a_pushed_box_is_carried_and_not_reset_to_the_lagging_map(sc):
    kind = describe(sc, "r1").boxes[0]
    tr = PushTracker(kind, sigma_r=0.01)
    tr.reset(np.array([3.0, 2.0, 0.0]), np.diag([0.01, 0.01, 0.01]) ** 2, 0.0)
    tr.moving = True  # the robot pushes it: the map's pose lags the box
    tr.carry((0.0, 0.5), sigma_m=0.02)
    tr.prior(np.array([3.0, 2.1, 0.0]), np.eye(3) * 1e-4, 5.0)
    assert np.allclose(tr.pose, [3.0, 2.5, 0.0]) and tr.P[1, 1] > 0.02**2
    # at rest, a map update is taken when no fit agreed lately, and the process noise is tiny
    tr.moving = False
    tr.prior(np.array([3.0, 2.45, 0.0]), np.eye(3) * 1e-4, 6.0)
    assert np.allclose(tr.pose, [3.0, 2.45, 0.0])
    tr.predict(16.0)
    assert tr.P[0, 0] < 1e-3


def test_a_box_carried_unseen_is_not_reset_to_where_the_map_lost_it(sc):
    # A team pushed the box 2.5 m without a fit (docked, the laser sees little but the face):
    # the map heard nothing and keeps it where the push began. Once the box rests, that pose
    # must not replace the carried estimate (heavy seed 3: a member's estimate jumped 1.9 m
    # back, the team's estimates disagreed and the goal was never declared delivered).
    kind = describe(sc, "r1").boxes[0]
    tr = PushTracker(kind, sigma_r=0.01)
    tr.reset(np.array([3.0, 2.0, 0.0]), np.diag([0.01, 0.01, 0.01]) ** 2, 0.0)
    tr.moving = True
    for _ in range(50):
        tr.carry((0.0, 0.05), sigma_m=0.004)
    tr.moving = False
    tr.prior(np.array([3.0, 2.56, 0.0]), np.eye(3) * 1e-4, 20.0)
    assert np.allclose(tr.pose, [3.0, 4.5, 0.0])
    assert tr.priors_refused == 1
    # a map pose near the carried one (a team mate's fits) is still taken
    tr.prior(np.array([3.0, 4.46, 0.0]), np.eye(3) * 1e-4, 21.0)
    assert np.allclose(tr.pose, [3.0, 4.46, 0.0])


def test_loosen_widens_the_covariance_to_a_floor_only(sc):
    tr = PushTracker(describe(sc, "r1").boxes[0], sigma_r=0.01)
    tr.reset(np.array([3.0, 2.0, 0.0]), np.diag([0.01, 0.2, 0.001]) ** 2, 0.0)
    tr.loosen(0.08, math.radians(3.0))
    np.testing.assert_allclose(np.sqrt(np.diag(tr.P)), [0.08, 0.2, math.radians(3.0)])
    np.testing.assert_allclose(tr.pose, [3.0, 2.0, 0.0])


def look_from_afar(sc, prior_error, seconds=2.0, others=(), map_every_s=None):
    """r1 stands 1.6 m off b1's -x, -y corner, looking at it (both faces in view); the tracker
    starts from the truth plus ``prior_error``: the final error and the tracker. With
    ``map_every_s``, the map repeats that wrong pose (sure of it, 2 cm) that often."""
    w = World(sc)
    w.teleport("r1", (1.6, 0.9, math.atan2(2.0 - 0.9, 3.0 - 1.6)))
    s = Sampler(w)
    tr = PushTracker(describe(sc, "r1").boxes[0], sigma_r=0.01)
    tr.reset(np.array(w.box_pose("b1")) + prior_error, np.diag([0.05, 0.05, 0.05]) ** 2, 0.0)
    tr.moving = False
    tr.others = list(others)
    stale = np.array(w.box_pose("b1")) + prior_error
    next_map = 0.0 if map_every_s else math.inf
    while w.time < seconds:
        w.step()
        if w.time >= next_map:
            tr.prior(stale, np.diag([0.02, 0.02, 0.02]) ** 2, w.time)
            next_map += map_every_s
        for scan in s.sample(lambda rid: False).scans:
            if scan.robot_id == "r1":
                tr.scan(scan, (np.array(w.robot_pose("r1")), np.eye(3) * 1e-8))
    e = tr.pose - np.array(w.box_pose("b1"))
    e[2] = math.remainder(e[2], math.pi)
    return e, tr


def test_an_estimate_gone_wrong_is_taken_up_again_from_corner_fits(sc):
    # 20 cm and 30 deg off: every fit from the estimate is gated out (or does not converge);
    # fits seeded about it that see two faces, and agree scan after scan, restart the track.
    e, tr = look_from_afar(sc, np.array([0.15, 0.12, math.radians(30)]))
    assert tr.reacquired == 1
    assert np.hypot(*e[:2]) < 0.01 and abs(math.degrees(e[2])) < 1.0, e


def test_a_stale_map_pose_repeated_does_not_keep_the_track_from_being_taken_up(sc):
    # Kill seed 2 in the two-robot world: the dying pusher rolled the box on 0.2 m unseen, so
    # the map kept it behind, and the map's pose came every 0.2 s to the survivor at rest. Each
    # prior cleared the corner fits gathered to take the track up, so the 5th never came: every
    # fit was gated for 90 s, and the survivor's route ran into the true box.
    e, tr = look_from_afar(sc, np.array([-0.2, 0.0, 0.0]), seconds=3.0, map_every_s=0.2)
    assert tr.reacquired >= 1
    assert np.hypot(*e[:2]) < 0.01 and abs(math.degrees(e[2])) < 1.0, e


def test_a_fit_a_quarter_turn_from_the_estimate_is_not_taken_up(sc):
    # Kill seed 2: a corner seen with short stretches of its faces fits the rectangle turned a
    # quarter turn too; the track was taken up at 90 deg and the box delivered half a turn
    # round. Beyond reacquire_rad (60 deg) of the estimate, corner fits restart nothing, even
    # the true box's (here 80 deg off): the price of the limit is that an estimate so far off
    # waits for the map's pose (its prior) instead.
    e, tr = look_from_afar(sc, np.array([0.0, 0.0, math.radians(80)]))
    assert tr.reacquired == 0


def test_a_box_nearer_another_known_box_is_not_taken_up(sc):
    # The same view, but the map knows another box nearer the fits than the estimate is.
    e, tr = look_from_afar(sc, np.array([0.15, 0.12, math.radians(30)]), others=[(3.05, 2.0)])
    assert tr.reacquired == 0 and tr.fits == 0


def docked_beside_a_team_mate(mate_known: bool, seconds: float = 5.0):
    """r1 and r3 docked side by side on the heavy box's 1.2 m -y face (scenarios/heavy.toml),
    r1 tracking it from the truth; ``mate_known``: r1 is told where r3 is (its published pose,
    2 cm off). Returns the estimate's error at the end and the tracker."""
    hv = scenario.load(scenario.SCENARIO_DIR / "heavy.toml")
    w = World(hv)
    w.teleport("r1", (2.7, 1.49, math.pi / 2))
    w.teleport("r3", (3.3, 1.49, math.pi / 2))
    w.teleport("r2", (8.0, 6.0, 0.0))
    s = Sampler(w)
    kind = next(b for b in describe(hv, "r1").boxes if b.length_m > 1.1)
    tr = PushTracker(kind, sigma_r=0.01)
    tr.reset(np.array(w.box_pose("heavy")), np.diag([0.01, 0.01, 0.01]) ** 2, 0.0)
    mate = [np.array(w.robot_pose("r3")[:2]) + (0.02, -0.01)] if mate_known else []
    while w.time < seconds:
        w.step()
        for scan in s.sample(lambda rid: False).scans:
            if scan.robot_id == "r1":
                tr.scan(scan, (np.array(w.robot_pose("r1")), np.eye(3) * 1e-6), mate)
    e = tr.pose - np.array(w.box_pose("heavy"))
    e[2] = math.remainder(e[2], math.pi)
    return e, tr


def test_a_team_mate_beside_the_face_is_not_taken_for_the_box():
    # Told nothing, r1's fits take r3's body, pressed on the same face, for part of the box:
    # each such fit either pulls the estimate along the face (6 cm in 5 s with earlier numpy
    # and scipy) or lands too far from it and is gated (numpy 2.4, scipy 1.17: 3 fits of 50
    # scans, 22 gated), so the box goes unseen while it is pushed. Its beams read as misses:
    # the estimate stays, with a fit nearly every scan.
    e, tr = docked_beside_a_team_mate(mate_known=False)
    assert abs(e[0]) > 0.05 or tr.fits < 25, (e, tr.fits, tr.gated)
    e, tr = docked_beside_a_team_mate(mate_known=True)
    assert tr.masked > 0 and tr.fits >= 45  # nearly every scan of 5 s at 10 Hz
    assert np.hypot(*e[:2]) < 0.02 and abs(math.degrees(e[2])) < 2.0, e
