"""protocol/subscriptions.py agrees with what the processes declare, and with what they count.

Each node is built on a fake session that records its subscribers; every subscriber is then
handed a bad payload on one key of every payload kind it matches. The node must count exactly
one rejection under the table's schema for each kind the table lists, and none for the others
(ignored undecoded)."""

from __future__ import annotations

import argparse
import queue
import time
from collections import Counter

import pytest
import zenoh

from protocol import keys
from protocol import subscriptions as subs

FLEET = "f"
BAD = b"\xc1 never msgpack"


class FakeSample:
    def __init__(self, key: str, payload: bytes) -> None:
        self.key_expr = key
        self.kind = zenoh.SampleKind.PUT
        self._payload = payload

    @property
    def payload(self):
        return self

    def to_bytes(self) -> bytes:
        return self._payload


class FakeDeclared:
    def __init__(self, expr, handler=None) -> None:
        self.expr, self.handler = expr, handler
        self.q: queue.Queue = queue.Queue()
        self.matching_status = type("M", (), {"matching": True})()

    def recv(self):  # a channel subscriber (the view's camera ring)
        item = self.q.get(timeout=10)
        if item is None:
            raise zenoh.ZError("closed")
        return item

    def deliver(self, sample) -> None:
        if callable(self.handler):
            self.handler(sample)
        else:
            self.q.put(sample)

    def put(self, *_a, **_k) -> None:
        pass

    def undeclare(self) -> None:
        self.q.put(None)


class FakeLiveliness:
    def __init__(self) -> None:
        self.subscribers: list[FakeDeclared] = []

    def declare_subscriber(self, expr, handler=None, **_k):
        d = FakeDeclared(str(expr), handler)
        self.subscribers.append(d)
        return d

    def declare_token(self, expr):
        return FakeDeclared(str(expr))


class FakeSession:
    def __init__(self) -> None:
        self.subscribers: list[FakeDeclared] = []
        self._liveliness = FakeLiveliness()

    def declare_subscriber(self, expr, handler=None, **_k):
        d = FakeDeclared(str(expr), handler)
        self.subscribers.append(d)
        return d

    def declare_publisher(self, expr, **_k):
        return FakeDeclared(str(expr))

    def declare_queryable(self, expr, *_a, **_k):
        return FakeDeclared(str(expr))

    def liveliness(self):
        return self._liveliness

    def delete(self, *_a, **_k) -> None:
        pass


def world_node(session):
    from world_sim.node import WorldNode
    from world_sim.scenario import DEFAULT_SCENARIO, load
    from world_sim.world import World

    node = WorldNode(session, World(load(DEFAULT_SCENARIO)), FLEET, 0.0, test_commands=True)
    return node, node.errors, node.close


def robot_node(session):
    from robots.node import RobotNode

    node = RobotNode(session, FLEET, "r1", make_core=lambda _enc: None)
    return node, node.errors, node.close


def coordinator_node(session):
    from coordinator.dispatch import Dispatcher
    from coordinator.node import CoordinatorNode, add_arguments, build_core

    p = argparse.ArgumentParser()
    add_arguments(p)
    node = CoordinatorNode(session, FLEET, "coordinator", build_core(p.parse_args([]), None),
                           None, dispatcher=Dispatcher(source="coordinator"))
    node.start()
    return node, node.errors, node.close


def view_feed(session):
    from viewer.state import FleetState
    from viewer.view import Feed, StateSink

    feed = Feed(session, FLEET, [StateSink(FleetState(FLEET))])
    feed.start()
    return feed, feed.errors, feed.close


NODES = {"world": (world_node, "r1", {"--test-commands"}),
         "robot": (robot_node, "r1", set()),
         "coordinator": (coordinator_node, None, set()),
         "view": (view_feed, None, set())}


@pytest.mark.parametrize("role", sorted(NODES))
def test_the_table_is_what_the_process_declares_and_counts(role):
    make, ident, flags = NODES[role]
    session = FakeSession()
    _node, errors, close = make(session)
    try:
        table = subs.subscriptions(role, frozenset(flags))
        declared = sorted(d.expr for d in session.subscribers)
        assert declared == sorted(s.key_expr(FLEET, ident) for s in table)
        expected: Counter[str] = Counter()
        for d in session.subscribers:
            [entry] = [s for s in table if s.key_expr(FLEET, ident) == d.expr]
            for kind in subs.PAYLOAD_KINDS:
                key = subs.example_key(kind, FLEET, robot_id=ident or "r1")
                if not subs.matches(d.expr, key):
                    continue
                d.deliver(FakeSample(key, BAD))
                schema = entry.schema_of(kind)
                if schema is not None:
                    expected[schema] += 1
        assert expected, "no kind of this process's table was exercised"
        deadline = time.monotonic() + 10
        while errors.snapshot() != dict(expected) and time.monotonic() < deadline:
            time.sleep(0.02)  # the view's camera ring is drained by its own thread
        assert errors.snapshot() == dict(expected)
    finally:
        close()


def test_receivers_of_a_key_follow_the_table():
    procs = {"world": ("world", None, frozenset()),
             "robot-r1": ("robot", "r1", frozenset()),
             "robot-r2": ("robot", "r2", frozenset()),
             "coordinator": ("coordinator", None, frozenset()),
             "view": ("view", None, frozenset())}
    got = {r.name: r.schema for r in subs.receivers(keys.scan(FLEET, "r1"), FLEET, procs)}
    assert got == {"robot-r1": "boxpush.Scan", "view": "boxpush.Scan"}
    got = {r.name for r in subs.receivers(keys.map_box(FLEET, "b1"), FLEET, procs)}
    assert got == {"robot-r1", "robot-r2", "view"}
    assert subs.receivers(keys.teleport(FLEET), FLEET, procs) == []
    procs["world"] = ("world", None, frozenset({"--test-commands"}))
    assert [r.name for r in subs.receivers(keys.teleport(FLEET), FLEET, procs)] == ["world"]
    [cam] = [r for r in subs.receivers(keys.camera(FLEET, "r2"), FLEET, procs)
             if r.name == "view"]
    assert cam.latest_only
    assert subs.receivers(keys.truth(FLEET), FLEET, procs) == []
