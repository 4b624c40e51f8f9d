"""coordinator.ordering.ObservationOrder: batches released in (stamp, robot_id, seq) order once
every acking robot's watermark has passed them, whatever order the network delivered them in."""

from __future__ import annotations

import math
import random

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from coordinator.ordering import ObservationOrder
from protocol import messages as m


def _pose(x=1.0, y=2.0, theta=0.1):
    return m.PoseCov(x=x, y=y, theta=theta, covariance=np.eye(3) * 0.01)


def batch(rid: str, seq: int, stamp: float, empty: bool = False) -> m.BoxObservations:
    obs = () if empty else (m.BoxObservation(pose=_pose(stamp, seq), relative=_pose(),
                                             robot_pose=_pose()),)
    return m.BoxObservations(stamp=stamp, seq=seq, source=rid, robot_id=rid, observations=obs)


def key(b: m.BoxObservations):
    return (b.stamp, b.robot_id, b.seq)


def keys(bs):
    return [key(b) for b in bs]


def test_no_acking_robots_batches_pass_at_once():
    o = ObservationOrder()
    assert o.watermark(0.0) == math.inf
    assert o.release(0.0) == []
    b1, b2, b3 = batch("r1", 3, 5.0), batch("r2", 0, 1.0), batch("r1", 2, 1.0, empty=True)
    for b in (b1, b2, b3):
        o.push(b)
    assert o.pending == 3
    out = o.release(0.0)
    assert out[0] is b3 and out[1] is b2 and out[2] is b1  # (1.0, r1), (1.0, r2), (5.0, r1)
    assert o.pending == 0
    assert o.release(0.0) == []


def test_held_until_every_acking_robot_reaches_its_stamp():
    o = ObservationOrder()
    o.ack("r1", 0, 1.0, now_wall=0.0)
    o.ack("r2", 0, 0.5, now_wall=0.0)
    assert o.watermark(0.0) == 0.5
    b = batch("r1", 0, 0.8)
    o.push(b)
    assert o.release(0.1) == [] and o.pending == 1
    o.ack("r2", 1, 0.79, now_wall=0.2)
    assert o.release(0.2) == []
    o.ack("r2", 2, 0.8, now_wall=0.3)  # a batch at exactly the watermark is in
    assert o.release(0.3) == [b]
    assert o.pending == 0


def test_an_earlier_batch_from_the_slow_robot_goes_first():
    o = ObservationOrder()
    o.ack("r1", 0, 0.0, 0.0)
    o.ack("r2", 0, 0.0, 0.0)
    late = batch("r1", 0, 2.0)
    o.push(late)
    o.ack("r1", 1, 2.0, 0.1)
    assert o.release(0.1) == []  # r2 has not got to 2.0 yet
    early = batch("r2", 0, 1.5)
    o.push(early)  # r2's batch, computed earlier, arrives later
    o.ack("r2", 1, 2.0, 0.2)
    assert o.release(0.2) == [early, late]


def test_a_robot_that_never_acks_does_not_hold_but_is_ordered():
    o = ObservationOrder()
    o.ack("r1", 0, 1.0, 0.0)
    b3 = batch("r3", 0, 2.0)
    b3_early = batch("r3", 1, 0.5)
    o.push(b3)
    o.push(b3_early)
    assert o.release(0.0) == [b3_early]
    o.ack("r1", 1, 2.0, 0.1)
    assert o.release(0.1) == [b3]


def test_release_order_is_stamp_robot_seq_for_any_push_order():
    batches = [batch(rid, seq, stamp)
               for stamp in (0.1, 0.2, 0.2 + 1e-9, 1.0)
               for rid in ("r2", "a", "r1", "r10")
               for seq in (3, 0, 1)]
    want = sorted(keys(batches))
    for seed in range(20):
        shuffled = batches[:]
        random.Random(seed).shuffle(shuffled)
        o = ObservationOrder()
        for b in shuffled:
            o.push(b)
        assert keys(o.release(0.0)) == want


def test_identical_keys_do_not_compare_the_messages():
    # Two batches with the same (stamp, robot, seq), e.g. a duplicate: kept in push order.
    o = ObservationOrder()
    a, b = batch("r1", 1, 1.0), batch("r1", 1, 1.0)
    o.push(a)
    o.push(b)
    out = o.release(0.0)
    assert out[0] is a and out[1] is b


@st.composite
def deliveries(draw):
    """Per robot, an in-order stream of batches and acks as the robot publishes them (each
    ack after the batches it covers); then a random interleaving of the robots' streams, as the
    network may deliver them (per publisher in order). Every robot has acked the start (stamp
    0) before anything else arrives: one that has never acked holds nothing."""
    rids = draw(st.lists(st.sampled_from(["r1", "r2", "r3", "x"]), min_size=1, max_size=4,
                         unique=True))
    streams = {}
    for rid in rids:
        steps = draw(st.lists(st.integers(1, 5), min_size=1, max_size=12))
        events, t, seq, ack_seq = [], 0, 0, 1
        for dt in steps:
            t += dt
            for _ in range(draw(st.integers(0, 2))):
                events.append(("batch", rid, seq, t * 0.01))
                seq += 1
            if draw(st.booleans()):
                events.append(("ack", rid, ack_seq, t * 0.01))
                ack_seq += 1
        events.append(("ack", rid, ack_seq, 1.0))  # every robot gets to the end (t <= 0.6)
        streams[rid] = events
    order = draw(st.permutations([rid for rid, ev in streams.items() for _ in ev]))
    cursor = dict.fromkeys(streams, 0)
    out = [("ack", rid, 0, 0.0) for rid in rids]
    for rid in order:
        out.append(streams[rid][cursor[rid]])
        cursor[rid] += 1
    return out


@settings(max_examples=200, deadline=None)
@given(events=deliveries(), release_every=st.integers(1, 4))
def test_released_in_global_order_for_any_interleaving(events, release_every):
    o = ObservationOrder(hold_timeout_s=1e9)
    pushed, released = [], []
    for i, (kind, rid, seq, stamp) in enumerate(events):
        if kind == "batch":
            b = batch(rid, seq, stamp)
            pushed.append(b)
            o.push(b)
        else:
            o.ack(rid, seq, stamp, now_wall=float(i))
        if i % release_every == 0:
            w = o.watermark(float(i))
            got = o.release(float(i))
            assert all(b.stamp <= w for b in got)
            released += got
        assert o.pending == len(pushed) - len(released)
    released += o.release(float(len(events)))
    assert o.pending == 0
    assert keys(released) == sorted(keys(pushed))


def test_liveliness_lost_no_longer_holds():
    o = ObservationOrder()
    o.ack("r1", 0, 5.0, 0.0)
    o.ack("r2", 0, 1.0, 0.0)
    b = batch("r1", 0, 3.0)
    o.push(b)
    assert o.release(0.0) == []
    o.alive("r2", False)
    assert "r2" not in o.robots
    assert o.watermark(0.0) == 5.0
    assert o.release(0.0) == [b]
    o.alive("r3", False)  # unknown: nothing happens
    o.alive("r3", True)
    assert set(o.robots) == {"r1"}


def test_liveliness_back_needs_an_ack_to_hold_again():
    o = ObservationOrder()
    o.ack("r2", 4, 1.0, 0.0)
    o.alive("r2", False)
    o.alive("r2", True)  # the token is back, but no ack yet: does not hold
    assert o.watermark(0.0) == math.inf
    o.ack("r2", 0, 0.2, 0.1)  # a fresh start
    assert o.watermark(0.1) == 0.2


def test_silent_robot_stops_holding_after_timeout_and_holds_again_after_an_ack():
    o = ObservationOrder(hold_timeout_s=2.0)
    o.ack("r1", 0, 10.0, now_wall=100.0)
    o.ack("r2", 0, 1.0, now_wall=100.0)
    b = batch("r1", 0, 5.0)
    o.push(b)
    for now in (100.0, 101.0, 101.999):
        assert o.watermark(now) == 1.0
        assert o.release(now) == []
    o.ack("r1", 1, 10.5, now_wall=101.5)  # r1 keeps talking; r2 is silent since 100
    assert o.watermark(102.0) == 10.5  # r2 silent for hold_timeout_s: no longer holds
    assert o.release(102.0) == [b]
    late = batch("r1", 1, 7.0)
    o.push(late)
    o.ack("r2", 1, 6.0, now_wall=103.0)  # r2 is back: holds again from its ack
    assert o.watermark(103.0) == 6.0
    assert o.release(103.0) == []
    o.ack("r2", 2, 8.0, now_wall=103.1)
    assert o.release(103.1) == [late]


def test_all_silent_means_no_one_holds():
    o = ObservationOrder(hold_timeout_s=0.5)
    o.ack("r1", 0, 1.0, now_wall=0.0)
    o.push(batch("r1", 0, 3.0))
    assert o.release(0.4) == []
    assert len(o.release(0.5)) == 1
    assert o.watermark(0.5) == math.inf


def test_old_acks_ignored_seq_zero_accepted():
    o = ObservationOrder(hold_timeout_s=2.0)
    o.ack("r1", 5, 3.0, now_wall=0.0)
    o.ack("r1", 4, 1.0, now_wall=0.5)  # older
    o.ack("r1", 5, 2.0, now_wall=0.5)  # duplicate
    assert o.watermark(0.5) == 3.0
    assert o.robots["r1"].seq == 5
    # An ignored ack does not count as hearing from the robot either.
    assert o.watermark(2.0) == math.inf
    o.ack("r1", 6, 4.0, now_wall=2.0)
    assert o.watermark(2.0) == 4.0
    o.ack("r1", 0, 0.1, now_wall=2.1)  # seq 0: a restarted robot, its stamp starts again
    assert o.watermark(2.1) == 0.1 and o.robots["r1"].seq == 0
    b = batch("r1", 0, 0.2)
    o.push(b)
    assert o.release(2.1) == []
    o.ack("r1", 1, 0.2, now_wall=2.2)
    assert o.release(2.2) == [b]


def test_pending_counts():
    o = ObservationOrder()
    o.ack("r1", 0, 0.0, 0.0)
    assert o.pending == 0
    for i in range(5):
        o.push(batch("r1", i, 0.1 * (i + 1)))
    assert o.pending == 5
    o.ack("r1", 1, 0.25, 0.0)
    assert len(o.release(0.0)) == 2
    assert o.pending == 3
    o.ack("r1", 2, 1.0, 0.0)
    assert len(o.release(0.0)) == 3
    assert o.pending == 0


def test_batches_of_a_world_since_restarted_are_dropped_and_the_rest_released_in_order():
    o = ObservationOrder()
    o.ack("r1", 0, 0.0, 0.0)
    for b in (batch("r1", 1, 19.8), batch("r1", 2, 0.4), batch("r1", 3, 20.0), batch("r1", 4, 0.2)):
        o.push(b)
    assert o.drop_after(0.5) == 2 and o.pending == 2
    o.ack("r1", 5, 0.5, 0.1)
    assert keys(o.release(0.1)) == [(0.2, "r1", 4), (0.4, "r1", 2)]
    assert o.drop_after(0.5) == 0
