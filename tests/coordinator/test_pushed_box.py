"""A box a robot says it pushes is tracked as it moves: one id from start to goal, the pushed
process noise (coordinator/core.py ``pushing``)."""

from __future__ import annotations

import math

import numpy as np

from coordinator.core import assemble
from protocol import frames as F
from protocol import messages as msgs

R = np.diag([0.003, 0.003, math.radians(0.5)]) ** 2
P_ROBOT = np.diag([0.001, 0.001, 0.0005]) ** 2


def seen(box, robot, stamp, rng, seq) -> msgs.BoxObservations:
    z = F.relative(robot, box) + rng.normal(0.0, np.sqrt(np.diag(R)))
    glob, P = F.compose_with_cov(robot, P_ROBOT, z, R)
    o = msgs.BoxObservation(pose=msgs.PoseCov.from_arrays(glob, P),
                            relative=msgs.PoseCov.from_arrays(z, R),
                            robot_pose=msgs.PoseCov.from_arrays(robot, P_ROBOT), face="",
                            size=msgs.BoxSize(box_type="1x0_5", length_m=1.0, width_m=0.5))
    return msgs.BoxObservations(stamp=stamp, seq=seq, source="r1", robot_id="r1",
                                observations=[o])


def push(say_pushing: bool, speed=0.25, turn=0.1, seconds=20.0):
    """r1 observes b at rest for 2 s, then pushes it along an arc for ``seconds``; returns the
    coordinator and the true final pose."""
    rng = np.random.default_rng(3)
    coord = assemble()
    box = np.array([3.0, 2.0, 0.0])
    t, seq = 0.0, 0
    while t < 2.0:
        coord.process_batch(seen(box, F.compose(box, [-0.7, 0.0, 0.0]), t, rng, seq))
        t, seq = t + 0.1, seq + 1
    while t < 2.0 + seconds:
        box = box + 0.1 * np.array([speed * math.cos(box[2]), speed * math.sin(box[2]), turn])
        if say_pushing:
            coord.pushing(next(iter(coord.tracks)), t)
        coord.process_batch(seen(box, F.compose(box, [-0.7, 0.0, 0.0]), t, rng, seq))
        t, seq = t + 0.1, seq + 1
    return coord, box


def test_a_pushed_box_keeps_its_id_and_its_map_pose_follows_it():
    coord, box = push(True)
    (t,) = coord.tracks.values()  # never re-created, never a second track
    assert t.serial == 1
    assert t.state == "confirmed"
    assert np.hypot(*(t.mean[:2] - box[:2])) < 0.01
    assert abs(F.wrap_angle(t.mean[2] - box[2])) < math.radians(1.0)


def test_unannounced_the_same_motion_breaks_the_track():
    # Without the robot's word the slow-drift process noise cannot follow a box at 0.25 m/s:
    # the tracks multiply (what pushing() prevents).
    coord, _ = push(False)
    assert len(coord.tracks) > 1


def test_what_robots_say_they_push_is_kept_only_for_boxes_of_the_map():
    """A robot's word on a box id the map does not have (a stale id, a bad robot) holds
    nothing; a box removed from the map takes its hold with it: nothing grows without bound."""
    rng = np.random.default_rng(1)
    coord = assemble()
    box = np.array([3.0, 2.0, 0.0])
    for seq in range(20):
        coord.process_batch(seen(box, F.compose(box, [-0.7, 0.0, 0.0]), 0.1 * seq, rng, seq))
    [bid] = coord.tracks
    for i in range(10_000):
        coord.pushing(f"nobox{i}", 2.0)
    coord.pushing(bid, 2.0)
    assert coord.pushed == {bid: 2.0}
    coord.tick(1e6)  # long unseen: removed
    assert bid not in coord.tracks and coord.pushed == {}


def test_a_box_at_rest_between_pushes_does_not_take_another_box_seen_nearby():
    """Backing off and going round its box (reposition) or waiting docked (wait), a pusher
    holds the box still: the map keeps the slow drift for it, and another robot's fit of a
    box 1.8 m away, 23 s later, is a box of its own, not the pushed one moved (with the pushed
    process noise over those 23 s it passed the association gate and took that track)."""
    coord, box = push(True)
    (bid,) = coord.tracks
    before = coord.tracks[bid].mean.copy()
    t = 22.0
    rng = np.random.default_rng(5)
    while t < 45.0:
        coord.pushing(bid, t, "reposition")
        t += 0.5
    other = box + np.array([-0.1, 1.8, 1.0])
    coord.process_batch(seen(other, F.compose(other, [-1.0, 0.0, 0.0]), t, rng, 1000))
    assert len(coord.tracks) == 2
    assert np.allclose(coord.tracks[bid].mean, before)
    assert not coord._is_pushed(bid, t)
    coord.pushing(bid, t, "push")
    assert coord._is_pushed(bid, t)
