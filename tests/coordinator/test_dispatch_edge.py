"""The dispatcher's edge under malformed goals on ever new ids: each one's failed status is put
once on its key, without a publisher declared per id, and only the newest MAX_REFUSED are kept
to answer queries (before, each held a declared publisher and its status for good: about 3.5 KB
of coordinator memory per id, and a coordinator slowed to a crawl after thousands)."""

from __future__ import annotations

import logging
from dataclasses import replace

import zenoh

from coordinator import dispatch_edge
from coordinator.dispatch import Dispatcher
from coordinator.dispatch_edge import DispatchEdge
from protocol import codec, keys
from protocol import messages as m
from protocol.session import ErrorCounter

F = "f"


class Sample:
    def __init__(self, key: str, payload: bytes) -> None:
        self.key_expr, self.kind, self._p = key, zenoh.SampleKind.PUT, payload

    @property
    def payload(self):
        return self

    def to_bytes(self) -> bytes:
        return self._p


class Declared:
    def __init__(self, session, key, handler=None) -> None:
        self.session, self.key, self.handler = session, key, handler

    def put(self, payload, **_k) -> None:
        self.session.puts.append((self.key, payload))

    def undeclare(self) -> None:
        pass


class Session:
    def __init__(self) -> None:
        self.publishers: list[str] = []
        self.subscribers: list[Declared] = []
        self.puts: list[tuple[str, bytes]] = []

    def declare_publisher(self, key, **_k):
        self.publishers.append(str(key))
        return Declared(self, str(key))

    def declare_subscriber(self, key, handler):
        d = Declared(self, str(key), handler)
        self.subscribers.append(d)
        return d

    def declare_queryable(self, key, *_a, **_k):
        return Declared(self, str(key))

    def put(self, key, payload, **_k) -> None:
        self.puts.append((str(key), payload))


class Query:
    def __init__(self, key: str) -> None:
        self.key_expr = zenoh.KeyExpr(key)
        self.replies: list[tuple[str, bytes]] = []

    def reply(self, key, payload, **_k) -> None:
        self.replies.append((key, payload))

    def drop(self) -> None:
        pass


def _edge():
    session, items = Session(), []
    edge = DispatchEdge(session, F, Dispatcher(source="coordinator"), items.append,
                        ErrorCounter(logging.getLogger("test")))
    edge.start()
    [goals] = [d for d in session.subscribers if d.key == keys.all_goals(F)]
    return edge, session, items, goals


def _handle(edge, items, now=1.0) -> None:
    for item in items:
        edge.goal(item[1], item[2], item[3], now)
    items.clear()
    edge.publish(now)


def test_malformed_goals_on_new_ids_cost_no_publisher_and_bounded_memory():
    edge, session, items, goals = _edge()
    n = dispatch_edge.MAX_REFUSED + 500
    for i in range(n):
        goals.handler(Sample(keys.goal(F, f"g{i}"), b"\xc1 junk"))
        if i % 100 == 99:
            _handle(edge, items)
    _handle(edge, items)
    assert edge.errors.counts[m.Goal.SCHEMA] == n
    assert [k for k in session.publishers if k.endswith("/status")] == []
    assert len(session.puts) == n
    for i in (0, n - 1):
        key, payload = session.puts[i]
        st = codec.decode(payload, m.GoalStatus)
        assert key == keys.goal_status(F, f"g{i}") and st.goal_id == f"g{i}"
        assert st.state == "failed" and st.reason.startswith("malformed goal")
    assert len(edge._refused_kept) == dispatch_edge.MAX_REFUSED
    q = Query(keys.goal_status(F, f"g{n - 1}"))
    edge._on_query(q)
    assert [k for k, _ in q.replies] == [keys.goal_status(F, f"g{n - 1}")]
    q = Query(keys.goal_status(F, "g0"))  # among the oldest: no longer kept
    edge._on_query(q)
    assert q.replies == []


def test_a_refused_id_then_put_right_is_the_dispatchers_goal():
    edge, session, items, goals = _edge()
    goals.handler(Sample(keys.goal(F, "g1"), b"\xc1 junk"))
    _handle(edge, items)
    goal = m.Goal(stamp=0.0, seq=0, source="user", goal_id="g1", box_id="b1",
                  pose=m.Pose2D(x=1.0, y=2.0, theta=0.0))
    goals.handler(Sample(keys.goal(F, "g1"), codec.encode(goal)))
    _handle(edge, items)
    assert session.publishers.count(keys.goal_status(F, "g1")) == 1
    last = codec.decode(session.puts[-1][1], m.GoalStatus)
    assert last.goal_id == "g1" and "malformed" not in last.reason
    q = Query(keys.goal_status(F, "g1"))
    edge._on_query(q)
    [(_, payload)] = q.replies
    assert "malformed" not in codec.decode(payload, m.GoalStatus).reason


def test_finished_goals_beyond_the_cap_are_forgotten_with_their_publishers(monkeypatch):
    edge, session, items, goals = _edge()
    edge.dispatcher.params = replace(edge.dispatcher.params, keep_finished=50)
    undeclared: list[str] = []
    monkeypatch.setattr(Declared, "undeclare", lambda self: undeclared.append(self.key))
    n = 200
    for i in range(n):  # cancelled before ever active: each one a finished goal at once
        goal = m.Goal(stamp=float(i), seq=i, source="user", goal_id=f"g{i:03d}",
                      pose=m.Pose2D(x=0.0, y=0.0, theta=0.0), cancel=True)
        goals.handler(Sample(keys.goal(F, goal.goal_id), codec.encode(goal)))
        _handle(edge, items, now=1.0 + i)
    sent = {k for k, _ in session.puts}
    assert sent == {keys.goal_status(F, f"g{i:03d}") for i in range(n)}  # each said once
    kept = sorted(edge.dispatcher.goals)
    assert kept == [f"g{i:03d}" for i in range(n - 50, n)]
    assert sorted(edge._statuses) == kept and sorted(edge._status_pubs) == kept
    assert sorted(undeclared) == [keys.goal_status(F, f"g{i:03d}") for i in range(n - 50)]
    q = Query(keys.goal_status(F, "g000"))
    edge._on_query(q)
    assert q.replies == []
    q = Query(keys.goal_status(F, f"g{n - 1:03d}"))
    edge._on_query(q)
    assert [k for k, _ in q.replies] == [keys.goal_status(F, f"g{n - 1:03d}")]
