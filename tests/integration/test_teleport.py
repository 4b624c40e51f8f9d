"""A real world process kidnaps a robot on a Teleport sent over Zenoh (``--test-commands``),
at the sim time asked for; bad teleports are refused; without the flag nobody listens."""

from __future__ import annotations

import logging
import threading
import time

import pytest

from protocol import keys
from protocol import messages as m
from protocol.session import ErrorCounter, MessagePublisher, make_config, open_session, subscribe

pytestmark = pytest.mark.integration
TARGET = (8.0, 1.0, 2.0)  # open floor of the default world, right of box b2
R2_START = (5.0, 4.0)


class Truths:
    def __init__(self, session) -> None:
        self.lock = threading.Lock()
        self.items: list[tuple[float, dict[str, tuple[float, float, float]]]] = []
        self.sub = subscribe(session, keys.truth("default"), m.Truth, self._on,
                             ErrorCounter(logging.getLogger("test")))

    def _on(self, msg: m.Truth, _key: str) -> None:
        with self.lock:
            self.items.append((msg.stamp, {r.robot_id: tuple(r.pose.as_array())
                                           for r in msg.robots}))

    def newest(self) -> float:
        with self.lock:
            return self.items[-1][0] if self.items else -1.0

    def wait(self, stamp: float, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self.newest() < stamp and time.monotonic() < deadline:
            time.sleep(0.05)
        assert self.newest() >= stamp, f"no truth stamped {stamp} s within {timeout_s} s"


def wait_for(procs, name: str, text: str, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while text not in procs.log(name) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert text in procs.log(name), procs.log(name)


def teleport(pub: MessagePublisher, robot_id: str, pose, at_s: float) -> None:
    pub.put(m.Teleport(stamp=0.0, seq=pub.next_seq(), source="test", robot_id=robot_id,
                       pose=m.Pose2D.from_array(pose), at_s=at_s))


def test_teleport_over_zenoh_moves_the_robot_at_its_time(procs, router):
    world = procs.boxpush("world", "world", "--connect", router, "--realtime-factor", "2",
                          "--test-commands")
    wait_for(procs, "world", "world ready")
    with open_session(make_config(connect=[router], env={})) as session:
        truths = Truths(session)
        pub = MessagePublisher(session, keys.teleport("default"), m.Teleport)
        deadline = time.monotonic() + 10
        while not pub.matched and time.monotonic() < deadline:
            time.sleep(0.05)
        assert pub.matched, "the world does not subscribe to the teleport key"
        truths.wait(0.5)
        at = round(truths.newest() + 1.0, 1)
        teleport(pub, "r2", TARGET, at)
        teleport(pub, "r9", TARGET, 0.0)  # no such robot
        teleport(pub, "r3", (3.0, 2.0, 0.0), 0.0)  # onto box b1: refused when due
        session.put(keys.teleport("default"), b"\x00 not a teleport")
        truths.wait(at + 0.5)
        truths.sub.undeclare()
        pub.undeclare()
    with truths.lock:
        items = list(truths.items)
    before = [p["r2"] for s, p in items if s < at - 0.005]
    after = [p["r2"] for s, p in items if s >= at - 0.005]
    assert before and after
    assert all(abs(x - R2_START[0]) < 1e-6 and abs(y - R2_START[1]) < 1e-6 for x, y, _ in before)
    assert all(p == pytest.approx(TARGET, abs=1e-6) for p in after)
    assert items[-1][1]["r3"][:2] == pytest.approx((8.5, 6.5), abs=1e-6)  # r3 stayed
    assert world.poll() is None, procs.log("world")
    assert procs.stop(world) == 0
    log = procs.log("world")
    assert "teleported r2 to (8.000, 1.000, 2.000)" in log
    assert "no robot 'r9'" in log and "overlaps box b1" in log
    assert "test commands: teleports 1, refused 2" in log
    assert "boxpush.Teleport" in log  # the payload that did not decode, counted


def test_without_the_flag_nobody_listens(procs, router):
    procs.boxpush("world", "world", "--connect", router, "--realtime-factor", "2")
    wait_for(procs, "world", "world ready")
    with open_session(make_config(connect=[router], env={})) as session:
        truths = Truths(session)
        pub = MessagePublisher(session, keys.teleport("default"), m.Teleport)
        truths.wait(0.5)
        assert not pub.matched
        teleport(pub, "r2", TARGET, 0.0)
        t = truths.newest()
        truths.wait(t + 1.0)
        truths.sub.undeclare()
        pub.undeclare()
    with truths.lock:
        assert truths.items[-1][1]["r2"][:2] == pytest.approx(R2_START, abs=1e-6)
