"""The behaviour state machine, driven tick by tick with synthetic perception."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from robots.behaviour import (Behaviour, BehaviourParams, State, Visit, forward_clearance,
                              most_open_bearing)

DT = 0.02


@dataclass(frozen=True)
class B:
    colour: str
    bearing_rad: float
    confidence: float = 0.9


def open_scan(r=5.0):
    a = np.linspace(-math.pi / 2, math.pi / 2, 361)
    return np.column_stack([r * np.cos(a), r * np.sin(a)])


class Sim:
    """Integrates the commanded turn rate and speed to move a point robot."""

    def __init__(self, beh, pose=(0.0, 0.0, 0.0)):
        self.beh, self.pose, self.t = beh, np.array(pose, float), 0.0

    def tick(self, blobs=(), frame=True, points=None):
        theta = self.pose[2] if frame else None
        cmd = self.beh.step(self.t, self.pose, list(blobs), theta,
                            open_scan() if points is None else points)
        self.pose[2] = (self.pose[2] + cmd.omega_rad_s * DT + math.pi) % (2 * math.pi) - math.pi
        self.pose[0] += cmd.v_m_s * DT * math.cos(self.pose[2])
        self.pose[1] += cmd.v_m_s * DT * math.sin(self.pose[2])
        self.t += DT
        return cmd


def blob_towards(sim, xy, colour="red"):
    """The blob a camera at the sim's pose would see of a label at ``xy``."""
    b = math.atan2(xy[1] - sim.pose[1], xy[0] - sim.pose[0]) - sim.pose[2]
    b = (b + math.pi) % (2 * math.pi) - math.pi
    return [B(colour, b)] if abs(b) < math.radians(30) else []


def test_search_turns_clockwise_on_the_spot():
    sim = Sim(Behaviour())
    cmd = sim.tick()
    assert sim.beh.state is State.SEARCH
    assert cmd.v_m_s == 0.0 and cmd.omega_rad_s < 0.0


def test_search_centre_measure_report_move_on():
    target = (3.0, -1.0)
    sim = Sim(Behaviour())
    states = []
    for _ in range(2000):
        sim.tick(blob_towards(sim, target))
        states.append(sim.beh.state)
        if sim.beh.state is State.MEASURE:
            break
    assert State.CENTRE in states and sim.beh.state is State.MEASURE
    bearing = math.atan2(target[1], target[0]) - sim.pose[2]
    assert abs(bearing) <= sim.beh.params.centre_tol_rad + 0.02
    # MEASURE: the robot stands still, and asks for scans only after settling.
    cmd = sim.tick(blob_towards(sim, target))
    assert (cmd.v_m_s, cmd.omega_rad_s) == (0.0, 0.0)
    assert not sim.beh.wants_measurement(sim.t)
    for _ in range(20):
        sim.tick()
    assert sim.beh.wants_measurement(sim.t)
    sim.beh.measured(sim.t, target, ok=True)
    assert sim.beh.state is State.REPORT
    sim.tick()
    assert sim.beh.state is State.MOVE_ON
    # It turns past the face and does not centre on the same face again.
    seen = []
    for _ in range(600):
        sim.tick(blob_towards(sim, target))
        seen.append(sim.beh.state)
    assert State.CENTRE not in seen


def test_a_different_face_colour_is_still_a_target():
    sim = Sim(Behaviour())
    sim.beh.visits.append(Visit("red", (3.0, 0.0), 0.0))
    sim.tick([B("red", 0.0)])
    assert sim.beh.state is State.SEARCH
    sim.tick([B("green", 0.05)])
    assert sim.beh.state is State.CENTRE


def test_lost_blob_returns_to_search():
    sim = Sim(Behaviour(BehaviourParams(blob_lost_s=0.5)))
    sim.tick([B("blue", 0.4)])
    assert sim.beh.state is State.CENTRE
    for _ in range(40):
        sim.tick([])
    assert sim.beh.state is State.SEARCH


def test_low_confidence_blobs_are_ignored():
    sim = Sim(Behaviour())
    sim.tick([B("red", 0.1, confidence=0.2)])
    assert sim.beh.state is State.SEARCH


def test_full_turn_without_targets_drives_to_open_space_and_stops_before_obstacles():
    sim = Sim(Behaviour(BehaviourParams(drive_distance_m=10.0)))
    wall_x = 1.2  # a wall ahead at whatever heading the robot picks: points 1.2 m in front
    drove = False
    for _ in range(5000):
        pts = open_scan()
        if sim.beh.state is State.MOVE_ON and sim.beh._move_phase == "drive":
            a = np.linspace(-math.pi / 2, math.pi / 2, 361)
            d = wall_x - drove_dist(sim)
            pts = np.column_stack([d * np.ones_like(a), np.tan(a) * d]).clip(-8, 8)
        cmd = sim.tick(points=pts)
        if cmd.v_m_s > 0:
            drove = True
            sim.start = getattr(sim, "start", sim.pose[:2].copy())
        if drove and sim.beh.state is State.SEARCH:
            break
    assert drove
    travelled = drove_dist(sim)
    p = sim.beh.params
    assert travelled <= wall_x - p.robot_radius_m - p.stop_distance_m + 0.02


def drove_dist(sim):
    start = getattr(sim, "start", None)
    return 0.0 if start is None else float(np.hypot(*(sim.pose[:2] - start)))


def test_sensor_loss_stops_and_recovers():
    sim = Sim(Behaviour())
    sim.beh.sensors_lost(0.0)
    cmd = sim.tick([B("red", 0.0)])
    assert sim.beh.state is State.STOPPED and (cmd.v_m_s, cmd.omega_rad_s) == (0.0, 0.0)
    sim.beh.sensors_back(sim.t)
    assert sim.beh.state is State.SEARCH


def test_search_here_starts_a_full_turn_afresh_whatever_the_robot_did():
    sim = Sim(Behaviour())
    for _ in range(int(2.2 * math.pi / 0.6 / DT)):  # a full turn and a bit: it drives on
        sim.tick()
    assert sim.beh.state is State.MOVE_ON
    sim.beh.search_here(sim.t)  # a look's viewpoint (robots/look.py)
    assert sim.beh.state is State.SEARCH
    turned = 0.0
    while sim.beh.state is State.SEARCH:
        turned += abs(sim.tick().omega_rad_s) * DT
    assert turned == pytest.approx(2.0 * math.pi, abs=0.05)  # a whole turn from here
    sim.beh.sensors_lost(sim.t)
    sim.beh.search_here(sim.t)  # blind: it stays stopped
    assert sim.beh.state is State.STOPPED


def test_search_here_may_measure_again_the_faces_near_the_place_looked_at():
    beh = Behaviour()
    beh.visits = [Visit("red", (8.5, 8.5), 0.0), Visit("blue", (3.0, 3.0), 0.0)]
    beh.search_here(1.0, near=(8.4, 8.6), radius_m=1.3)
    assert beh.visits == [Visit("blue", (3.0, 3.0), 0.0)]


def test_forward_clearance_corridor():
    pts = np.array([[2.0, 0.1], [0.5, 1.0], [-1.0, 0.0], [1.5, -0.2]])
    assert forward_clearance(pts, 0.25) == 1.5
    assert forward_clearance(pts[:0], 0.25) == math.inf


def test_most_open_bearing_points_to_the_far_side():
    a = np.linspace(-math.pi / 2, math.pi / 2, 181)
    r = np.where(a > 0.5, 6.0, 1.0)
    b = most_open_bearing(np.column_stack([r * np.cos(a), r * np.sin(a)]),
                          np.random.default_rng(1))
    assert b > 0.5


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="search_turn_rad_s"):
        BehaviourParams(search_turn_rad_s=float("nan"))
