"""The coordinator node's sim clock across restarts, without Zenoh (a stand-in session): a
restarted robot (acking 0) is not a restarted world, and a restarted world is saved at once."""

from __future__ import annotations

import logging

import numpy as np

from bench.synthetic import batch, observation
from coordinator.core import assemble
from coordinator.node import CoordinatorNode
from coordinator.store import State, StateStore
from protocol import codec
from protocol import frames as F
from protocol import keys
from protocol import messages as msgs
from protocol.session import MessagePublisher

BOX = np.array([3.0, 1.0, 0.4])
ROBOTS = {"r1": np.array([0.0, 0.0, 0.3]), "r2": np.array([6.0, 2.0, 3.0])}


class _Pub:
    matching_status = type("M", (), {"matching": True})()

    def __init__(self, sent, key):
        self.sent, self.key = sent, key

    def put(self, payload):
        self.sent.append((self.key, payload))

    def undeclare(self):
        pass


class _Session:
    """What the node's loop uses of a zenoh.Session: publishers and deletes."""

    def __init__(self):
        self.sent = []

    def declare_publisher(self, key, **_kw):
        return _Pub(self.sent, key)

    def delete(self, key):
        self.sent.append((key, None))


def _scan(rid, stamp, seq):
    P_r = np.diag([0.02**2, 0.02**2, 0.01**2])
    R = np.diag([0.005**2, 0.005**2, 0.003**2])
    rel = F.relative(ROBOTS[rid], BOX)
    return batch(rid, stamp, [observation(ROBOTS[rid], P_r, rel, R, face="red")], seq)


class _Fleet:
    """Feeds a node what its subscribers would: liveliness, acks, observations, the clock."""

    def __init__(self, node, alive=True):
        self.node = node
        self.seq = {r: 0 for r in ROBOTS}
        for rid in ROBOTS if alive else ():
            self.alive(rid)

    def alive(self, rid, up=True):
        self.node._enqueue(("alive", rid, up))

    def ack(self, rid, stamp, seq=None):
        if seq is not None:
            self.seq[rid] = seq
        self.node._enqueue(("ack", rid, self.seq[rid], stamp))
        self.seq[rid] += 1

    def run_to(self, t0, t1, observe=True, step_s=0.5):
        """Clock and both robots' acks from t0 to t1; each robot sees the box every 2 s."""
        t = t0
        while t <= t1 + 1e-9:
            for rid in ROBOTS:
                if observe and round(t / step_s) % 4 == 0:
                    self.node._enqueue(("boxes", _scan(rid, t, self.seq[rid])))
                self.ack(rid, t)
            self.node._enqueue(("clock", t))
            self.node.step(timeout_s=0.0)
            t += step_s


def _node(tmp_path, state=None):
    store = StateStore(tmp_path / "state").lock()
    core = assemble() if state is None else assemble(tracks=state.tracks,
                                                      next_serial=state.next_serial,
                                                      now_s=state.now_s)
    node = CoordinatorNode(_Session(), "ctest", "coordinator", core, store, map_interval_s=0.0,
                           save_interval_s=3600.0)
    node._map_pub = MessagePublisher(node.session, keys.map_("ctest"), msgs.BoxMap)
    return node, store


def test_a_restarted_robot_is_not_a_restarted_world(tmp_path, caplog):
    caplog.set_level(logging.INFO, logger="boxpush.coordinator")
    node, store = _node(tmp_path)
    try:
        fleet = _Fleet(node)
        fleet.run_to(0.0, 45.0)
        assert [t.state for t in node.core.tracks.values()] == ["confirmed"]
        caplog.clear()
        # r2 restarts: its first ack is stamp 0, seq 0, while the world is at 45 s
        fleet.ack("r2", 0.0, seq=0)
        node.step(timeout_s=0.0)
        fleet.run_to(45.5, 50.0, observe=False)
        assert "went back" not in caplog.text
        assert [t.state for t in node.core.tracks.values()] == ["confirmed"], caplog.text
        assert abs(node.core.now_s - 50.0) < 1e-9
    finally:
        store.unlock()


def test_a_restarted_world_is_saved_at_once(tmp_path):
    node, store = _node(tmp_path)
    try:
        fleet = _Fleet(node)
        fleet.run_to(0.0, 45.0)
        node.save()
        assert store.load().now_s == 45.0
        n_sent = len(node.session.sent)
        # the world restarts: its clock starts again at 0, the robots follow it
        fleet.run_to(0.0, 2.0, observe=False)
        assert node.core.now_s == 2.0
        # saved when the clock went back (the save interval is an hour here)
        assert store.load().now_s < 2.0
        # and every box went out again, stamped on the new timeline
        boxes = [codec.decode(p) for k, p in node.session.sent[n_sent:]
                 if p is not None and "/map/boxes/" in k]
        assert boxes and all(b.stamp < 2.0 for b in boxes)
    finally:
        store.unlock()
    # a coordinator restarted from that state stamps its map on the world's new timeline
    node2, store2 = _node(tmp_path, state=StateStore(tmp_path / "state").load())
    try:
        with node2._lock:
            assert node2._map_message(0).stamp < 2.0
    finally:
        store2.unlock()


def test_a_world_restarted_soon_after_start_is_followed_at_once(tmp_path):
    # 20 s of sim time, less than clock_reset_s (30 s): the world's clock going back by any
    # margin is a restarted world, so the map's stamp follows it at once, the box kept.
    node, store = _node(tmp_path)
    try:
        fleet = _Fleet(node)
        fleet.run_to(0.0, 20.0)
        (track,) = node.core.tracks.values()
        age = node.core.now_s - track.stamp_s
        fleet.run_to(0.0, 1.0, observe=False)
        assert node.core.now_s == 1.0
        (after,) = node.core.tracks.values()
        assert after.state == "confirmed" and abs((1.0 - after.stamp_s) - (age + 1.0)) < 1e-9
        with node._lock:
            assert node._map_message(0).stamp == 1.0
    finally:
        store.unlock()


def _saved_after_20_s(tmp_path) -> State:
    """A coordinator that followed the world (one box) for 20 s and saved; its state."""
    node, store = _node(tmp_path)
    try:
        fleet = _Fleet(node)
        fleet.run_to(0.0, 20.0)
        node.save()
    finally:
        store.unlock()
    return StateStore(tmp_path / "state").load()


def test_a_coordinator_restored_after_the_world_restarted_takes_the_new_clock(tmp_path):
    # The world restarts at 20 s; the coordinator, down meanwhile, is restored from a state
    # saved at 20 s, and its first world clock says 3 s: the map is stamped 3 s at once, not
    # 20 s until the new world gets there, and the box it knew is still confirmed.
    state = _saved_after_20_s(tmp_path)
    assert state.now_s == 20.0
    node2, store2 = _node(tmp_path, state=state)
    try:
        fleet = _Fleet(node2)
        fleet.run_to(3.0, 3.5, observe=False)
        assert node2.core.now_s == 3.5
        assert [t.state for t in node2.core.tracks.values()] == ["confirmed"]
        with node2._lock:
            assert node2._map_message(0).stamp == 3.5
        assert store2.load().now_s <= 3.5  # saved on the new timeline at once
    finally:
        store2.unlock()


def test_a_restored_stamp_a_little_ahead_of_the_world_is_not_a_restart(tmp_path):
    state = _saved_after_20_s(tmp_path)
    node2, store2 = _node(tmp_path, state=state)
    try:
        fleet = _Fleet(node2, alive=False)
        fleet.run_to(19.5, 19.5, observe=False)  # the world's clock half a second behind it
        assert node2.core.now_s == 20.0
        assert [t.stamp_s for t in node2.core.tracks.values()] == [t.stamp_s for t in state.tracks]
    finally:
        store2.unlock()
