"""Pacing with real processes: the world waits for its robots, but a hung or dead robot never
stalls it (it is reported stalled and dropped from pacing, and rejoins when it catches up)."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from protocol import keys
from protocol import messages as m
from protocol.session import ErrorCounter, make_config, open_session, subscribe
from support import robot_config_files
from world_sim.scenario import DEFAULT_SCENARIO

pytestmark = pytest.mark.integration
SCEN = str(DEFAULT_SCENARIO)


class Clocks:
    """The world's newest shared clock, as a test subscriber sees it."""

    def __init__(self, session):
        self.lock = threading.Lock()
        self.clock: m.Clock | None = None
        self.errors = ErrorCounter(__import__("logging").getLogger("test"))
        self.sub = subscribe(session, keys.clock("default"), m.Clock, self.on_clock, self.errors)

    def on_clock(self, msg, _key):
        with self.lock:
            self.clock = msg

    def now(self) -> m.Clock | None:
        with self.lock:
            return self.clock

    def wait(self, cond, timeout, what):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            c = self.now()
            if c is not None and cond(c):
                return c
            time.sleep(0.1)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}; last {self.now()}")


def test_hung_robot_is_dropped_from_pacing_and_rejoins(procs, router, tmp_path):
    common = ["--connect", router]
    c1, c2 = robot_config_files(tmp_path, SCEN, "r1", "r2")
    r1 = procs.boxpush("robot-r1", "robot", c1, *common)
    r2 = procs.boxpush("robot-r2", "robot", c2, *common)
    procs.boxpush("world", "world", "--scenario", SCEN, "--realtime-factor", "0",
                  "--pace-timeout", "2", "--await", "robot/r1", "--await", "robot/r2", *common)
    with open_session(make_config(connect=[router], env={})) as session:
        clocks = Clocks(session)
        clocks.wait(lambda c: set(c.paced) == {"r1", "r2"} and c.stamp > 2.0, 60,
                    "both robots paced")

        os.kill(r2.pid, signal.SIGSTOP)  # hung: alive to Zenoh, but handles nothing
        try:
            t_stop = time.monotonic()
            held = clocks.now().stamp
            c = clocks.wait(lambda c: c.stalled == ("r2",), 30, "r2 reported stalled")
            waited = time.monotonic() - t_stop
            assert waited >= 1.5, "dropped before the pace timeout"
            # Held while it waited for r2: at most a few steps past where r2 stopped.
            assert c.stamp - held < 1.0, (held, c.stamp)
            # ... and then runs on without it.
            clocks.wait(lambda c2: c2.stamp > c.stamp + 5.0, 30, "the world running on")
            assert clocks.now().paced == ("r1",)
        finally:
            os.kill(r2.pid, signal.SIGCONT)
        clocks.wait(lambda c: c.stalled == () and set(c.paced) == {"r1", "r2"}, 60,
                    "r2 caught up and paced again")

        os.kill(r1.pid, signal.SIGKILL)  # dead: its liveliness token goes, it is dropped now
        r1.wait()
        t_kill = time.monotonic()
        c = clocks.wait(lambda c: c.paced == ("r2",), 10, "r1 dropped from pacing")
        assert time.monotonic() - t_kill < 5.0
        clocks.wait(lambda c2: c2.stamp > c.stamp + 5.0, 30, "the world running on")
        assert clocks.now().stalled == ()
        clocks.sub.undeclare()
