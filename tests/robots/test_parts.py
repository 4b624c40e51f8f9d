"""The robot's parts, each alone: the sample gate, the wheel kinematics, the range-noise
estimate, and the measurer's choice among the box catalogue on scans of simulated boxes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol import codec
from protocol import messages as m
from protocol.frames import compose_jacobians
from robots.config import BoxType, MeasureParams
from robots.gate import Admit, SampleGate
from robots.kinematics import wheel_speeds
from robots.localisation import range_bias_covariance, shared_box_covariance
from robots.measurer import BoxMeasurer, Measured, Pending, Refused, Target
from robots.range_noise import RangeNoise
from world_sim.scene import Box, Scene, arena_walls
from world_sim.sensors.laser import LaserSpec, simulate_scan

BIG = BoxType(name="big", length_m=1.0, width_m=0.5)
MID = BoxType(name="mid", length_m=0.8, width_m=0.6, faces=("red", "cyan", "blue", "magenta"))
SMALL = BoxType(name="small", length_m=0.6, width_m=0.4,
                faces=("yellow", "green", "magenta", "cyan"))
SPEC = LaserSpec(sigma_m=0.01)
WALLS = arena_walls(20.0, 16.0, origin=(-10.0, -8.0))
MOUNT = m.Pose2D(x=0.0, y=0.0, theta=0.0)
AT = (np.zeros(3), np.diag([1e-6, 1e-6, 1e-6]))


def enc(t, seq, rid="r1"):
    return m.Encoders(stamp=t, seq=seq, source="world", robot_id=rid, left_ticks=0, right_ticks=0,
                      ticks_per_rev=1024, wheel_radius_m=0.05, wheel_separation_m=0.3)


def test_gate_takes_fresh_samples_drops_stale_ones_and_sees_a_restart():
    g = SampleGate("r1", restart_jump_s=1.0, sensor_timeout_s=0.5)
    assert g.admit("encoders", enc(1.0, 5)) is Admit.TAKE and g.now == 1.0
    assert g.admit("encoders", enc(1.0, 5)) is Admit.DROP  # duplicate
    assert g.admit("encoders", enc(0.9, 6)) is Admit.DROP  # stamp went back a little
    assert g.admit("encoders", enc(1.1, 7, rid="r2")) is Admit.DROP
    assert g.counters == {"dropped_stale": 2, "wrong_robot": 1}
    assert g.faults(1.2) == ["no scan for more than 0.5 s", "no camera for more than 0.5 s"]
    assert g.admit("encoders", enc(2.0, 8)) is Admit.TAKE
    assert g.admit("encoders", enc(0.1, 1)) is Admit.RESTART and g.now == 0.1
    assert g.counters["world_restarts"] == 1 and g.silent("scan", 0.7)


def test_wheel_speeds_keep_the_curvature_under_the_limit():
    assert wheel_speeds(0.2, 0.0, 0.3, 0.5) == (0.2, 0.2)
    left, right = wheel_speeds(0.5, 2.0, 0.3, 0.5)  # 0.2 / 0.8 m/s asked: scaled by 0.625
    assert right == pytest.approx(0.5) and left == pytest.approx(0.125)
    assert (right - left) / (right + left) == pytest.approx(0.3 * 2.0 / (2 * 0.5))


def test_range_noise_moves_from_what_it_was_told_to_what_the_fits_show():
    n = RangeNoise(0.01, prior_dof=200)
    assert n.sigma_m == 0.01
    for _ in range(40):
        n.add(53, 0.015)  # 50 degrees of freedom each
    assert n.sigma_m == pytest.approx(math.sqrt((200e-4 + 40 * 53 * 2.25e-4) / 2200), rel=1e-12)
    assert 0.0145 < n.sigma_m < 0.0155  # RMS over n beams, n - 3 degrees of freedom
    before = n.sigma_m
    n.add(3, 1.0)  # no degrees of freedom: ignored
    assert n.sigma_m == before
    with pytest.raises(ValueError):
        RangeNoise(0.0)


def scan_of(box: Box, seed: int = 0) -> m.Scan:
    r = simulate_scan((0.0, 0.0, 0.0), Scene(walls=WALLS, boxes=(box,)), SPEC,
                      np.random.default_rng(seed))
    return m.Scan(stamp=1.0, seq=seed, source="world", robot_id="r1", frame_id="r1/laser",
                  mount=MOUNT, angle_min_rad=SPEC.angle_min_rad,
                  angle_max_rad=SPEC.angle_max_rad, angle_increment_rad=SPEC.angle_increment_rad,
                  range_min_m=SPEC.range_min_m,
                  range_max_m=SPEC.range_max_m, ranges=r.astype(np.float32))


def measure(catalogue, box: Box, colour: str, scans: int = 3, estimate: bool = True):
    meas = BoxMeasurer(catalogue, MeasureParams(measure_scans=scans, estimate_sizes=estimate),
                       RangeNoise(0.01))
    meas.begin(Target(colour))
    out = [meas.add(scan_of(box, seed=k), AT) for k in range(scans)]
    return meas, out


@pytest.mark.parametrize("kind, yaw", [(BIG, 0.5), (MID, 0.6), (SMALL, -0.5)])
def test_measurer_picks_the_kind_the_laser_saw(kind, yaw):
    """Two faces in view: each kind of box is named as itself and fitted at its true pose."""
    box = Box(pose=(2.5, 0.1, math.pi + yaw), length_m=kind.length_m, width_m=kind.width_m,
              faces=tuple(kind.faces))
    colour = kind.faces[0]
    meas, out = measure((BIG, MID, SMALL), box, colour)
    assert isinstance(out[0], Pending) and isinstance(out[1], Pending)
    assert isinstance(out[2], Measured), out
    obs = out[2].observation
    size = obs.size
    assert (size.box_type, size.length_m, size.width_m) == (kind.name, kind.length_m, kind.width_m)
    err = np.hypot(obs.pose.x - box.pose[0], obs.pose.y - box.pose[1])
    assert err < 0.02 and obs.face == colour
    assert meas.target is None  # ready for the next one


def test_one_face_end_on_cannot_tell_two_kinds_apart():
    """Only the 0.5 m red face in view, square on: a 1.0 m long box, or a 0.7 m one with the same
    end face? The laser cannot see the depth, and the measurer does not guess."""
    short = BoxType(name="short", length_m=0.7, width_m=0.5)
    box = Box(pose=(2.5, 0.0, math.pi), length_m=1.0, width_m=0.5)
    _, out = measure((BIG, short), box, "red", scans=1)
    assert out == [Refused("ambiguous size")]
    _, alone = measure((BIG,), box, "red", scans=1)  # with one kind it is a measurement
    assert isinstance(alone[0], Measured)
    _, other = measure((BIG, MID), box, "red", scans=1)  # MID's red face is 0.6 m: refuted
    assert isinstance(other[0], Measured) and other[0].observation.size.box_type == "big"


def test_a_kind_too_far_to_measure_does_not_let_a_smaller_one_take_its_place():
    box = Box(pose=(6.9, 0.3, math.pi + 0.6), length_m=1.0, width_m=0.5)
    _, alone = measure((BIG,), box, "red", scans=1)
    assert alone == [Refused("too far")]
    _, out = measure((BIG, MID), box, "red", scans=1)  # MID fits its beams too: still refused
    assert isinstance(out[0], Refused) and out[0].reason in ("too far", "ambiguous size")


def test_free_space_refutes_a_kind_bigger_than_the_box():
    box = Box(pose=(2.5, 0.2, math.pi + 0.5), length_m=0.6, width_m=0.4,
              faces=tuple(SMALL.faces))
    meas, out = measure((BIG, SMALL), box, "", scans=3)
    assert isinstance(out[-1], Measured) and out[-1].observation.size.box_type == "small"


def test_a_box_of_no_kind_is_measured_with_its_size_estimated():
    """A 0.7 x 0.45 box, two faces in view, standing clear: not in the catalogue, so its size
    comes from its outline, and the observation says the size was estimated."""
    box = Box(pose=(2.5, 0.2, math.pi + 0.6), length_m=0.7, width_m=0.45)
    _, out = measure((BIG, MID), box, "red")
    assert isinstance(out[-1], Measured), out
    obs = out[-1].observation
    assert obs.size.box_type == "" and abs(obs.size.length_m - 0.7) < 0.05
    assert abs(obs.size.width_m - 0.45) < 0.05
    assert np.hypot(obs.pose.x - box.pose[0], obs.pose.y - box.pose[1]) < 0.03
    assert obs.face == ""  # no layout known: the heading is known modulo pi only
    sd = np.sqrt(np.diag(obs.pose.covariance))[:2]
    assert (sd >= 0.01).all()  # the size's uncertainty is in the position's
    _, off = measure((BIG, MID), box, "red", estimate=False)  # the robot's default
    assert isinstance(off[0], Refused)


def test_one_face_gives_no_size():
    box = Box(pose=(2.5, 0.0, math.pi), length_m=0.7, width_m=0.45)  # square on: one face
    _, out = measure((BIG, MID), box, "red", scans=1)
    assert isinstance(out[0], Refused)


def test_measurer_gives_the_shared_part_only_when_told_it():
    """With the robot's shared pose covariance, the observation carries it (and the range
    offset) in the box's map frame; without it, the field is not given."""
    box = Box(pose=(2.5, 0.1, math.pi + 0.5), length_m=1.0, width_m=0.5)
    P = np.diag([0.03**2, 0.03**2, 0.01**2])
    P_shared = np.diag([0.01**2, 0.01**2, 0.003**2])
    params = MeasureParams(measure_scans=2)
    out = {}
    for name, shared in (("none", None), ("some", P_shared), ("all", P)):
        meas = BoxMeasurer((BIG,), params, RangeNoise(0.01))
        meas.begin(Target("red"))
        for k in range(2):
            res = meas.add(scan_of(box, seed=k), (np.zeros(3), P), P_shared=shared)
        assert isinstance(res, Measured), res
        out[name] = res.observation
    assert out["none"].shared is None
    obs = out["some"]
    rel = obs.relative.as_array()  # the mount is the base: laser frame = base frame
    offset = range_bias_covariance(rel, params.laser_bias_sigma_m)
    np.testing.assert_allclose(obs.shared, shared_box_covariance(np.zeros(3), P_shared,
                                                                 np.zeros(3), rel, offset),
                               atol=1e-15)
    np.testing.assert_allclose(obs.pose.covariance, out["none"].pose.covariance, atol=1e-15)
    # everything the pose says shared: what is left is the fit (without the range offset)
    J_a, J_b = compose_jacobians(np.zeros(3), rel)
    indep = out["all"].pose.covariance - out["all"].shared
    np.testing.assert_allclose(indep, J_b @ (obs.relative.covariance - offset) @ J_b.T,
                               atol=1e-12)
    assert codec.decode(codec.encode(m.BoxObservations(
        stamp=1.0, seq=0, source="r1", robot_id="r1", observations=[obs]))) is not None


@pytest.mark.parametrize("P_shared, why", [(np.diag([0.04**2, 0.0, 0.0]), "exceeds"),
                                           (np.diag([-1e-4, 0.0, 0.0]), "semi-definite"),
                                           (np.eye(2), "3x3")])
def test_measurer_refuses_a_shared_part_that_is_not_one(P_shared, why):
    meas = BoxMeasurer((BIG,), MeasureParams(measure_scans=1), RangeNoise(0.01))
    meas.begin(Target("red"))
    box = Box(pose=(2.5, 0.1, math.pi + 0.5), length_m=1.0, width_m=0.5)
    with pytest.raises(ValueError, match=why):
        meas.add(scan_of(box), (np.zeros(3), np.diag([0.03**2, 0.03**2, 0.01**2])), P_shared)
