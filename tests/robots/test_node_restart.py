"""robots/node.py's worker on a world restart, on a fake session (no Zenoh traffic): a restarted
world's queued samples are dropped and the core reset; one world's backlog is all handled."""

from __future__ import annotations

from collections import Counter

from protocol import messages as m


class _Declared:
    matching_status = type("M", (), {"matching": True})()

    def put(self, *_a, **_k) -> None:
        pass

    def delete(self, *_a, **_k) -> None:
        pass

    def undeclare(self) -> None:
        pass


class _Session:
    def declare_subscriber(self, *_a, **_k):
        return _Declared()

    declare_publisher = declare_queryable = declare_token = declare_subscriber

    def liveliness(self):
        return self


class _Core:
    """What the node asks of a RobotCore, recording the samples it is handed."""

    def __init__(self) -> None:
        self._seq: Counter = Counter()
        self.cfg = type("C", (), {"start_pose": (0.0, 0.0, 0.0)})()
        self.decode_errors, self.lag_s = 0, 0.0
        self.seen: list[tuple[str, float]] = []
        self.restarts: list[float] = []

    def on_encoders(self, msg):
        self.seen.append(("encoders", msg.stamp))
        return []

    def on_scan(self, msg):
        self.seen.append(("scan", msg.stamp))
        return []

    def world_restarted(self, stamp):
        self.restarts.append(stamp)


def enc(t, seq):
    return m.Encoders(stamp=t, seq=seq, source="world", robot_id="r1", left_ticks=0,
                      right_ticks=0, ticks_per_rev=1024, wheel_radius_m=0.05,
                      wheel_separation_m=0.3)


def tick(t, seq):
    return m.Clock(stamp=t, seq=seq, source="world", realtime_factor=0.0)


def node_and_core():
    from robots.node import RobotNode

    core = _Core()
    node = RobotNode(_Session(), "f", "r1", make_core=lambda _first: core)
    return node, core


def publish(node, t0, steps):
    """The world's samples of ``steps`` steps from ``t0``: encoders, then the tick."""
    for k in range(steps):
        t = round(t0 + 0.01 * k, 6)
        node._on_world(enc(t, k), "")
        node._on_world(tick(t, k), "")


def work(node) -> None:
    while not node.q.empty():
        node._handle(*node.q.get_nowait())


def test_a_backlog_of_one_world_is_all_handled_in_order():
    node, core = node_and_core()
    publish(node, 0.01, 900)  # 1800 queued before the worker takes any: a busy robot
    work(node)
    assert core.seen == [("encoders", round(0.01 + 0.01 * k, 6)) for k in range(900)]
    assert core.restarts == [] and node.timeline.stale == 0
    assert node._done == 9.0


def test_a_restarted_world_drops_the_old_backlog_and_resets_the_core():
    node, core = node_and_core()
    publish(node, 0.01, 10)
    work(node)  # the robot runs on the old world
    publish(node, 30.0, 400)  # its backlog of the old world, then the world is killed
    publish(node, 0.01, 20)  # the new world's first steps, heard before the worker gets there
    assert node.q.qsize() == 40  # the old world's taken out as the new world's first came
    work(node)
    assert core.restarts == [0.01]  # once, at the new world's first sample
    assert core.seen[10:] == [("encoders", round(0.01 + 0.01 * k, 6)) for k in range(20)]
    assert node._done == 0.2  # acking the new world's ticks
    assert node.stats_doc()["stale"] == 800 and node.stats_doc()["world_restarts"] == 1


def test_a_queue_full_of_the_old_world_still_takes_the_new_worlds_samples():
    node, core = node_and_core()
    node._enqueue("task", None)  # the dispatcher's: stays
    publish(node, 30.0, 1100)  # more than the queue holds: the worker far behind
    assert node.q.full() and node.errors.counts["queue_full"] == 201
    publish(node, 0.01, 20)
    assert node.errors.counts["queue_full"] == 201  # none of the new world's refused
    assert node.q.get_nowait()[0] == "task"
    work(node)
    assert core.seen == [("encoders", round(0.01 + 0.01 * k, 6)) for k in range(20)]
    assert node.stats_doc()["stale"] == 1999
