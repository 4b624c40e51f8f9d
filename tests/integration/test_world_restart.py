"""A world SIGKILLed and restarted while a robot still has a backlog of it (a robot that joined
the running world and is too slow to catch up: the world does not wait for it meanwhile): the
robot drops the dead world's queued samples and answers the new world at once, instead of first
working through them (robots/timeline.py, robots/node.py)."""

from __future__ import annotations

import json
import os
import signal
import sys
import time

import pytest

from protocol.session import make_config, open_session
from support import LocalFleet, child_env
from watch import Watch, wait_for
from world_sim.scenario import DEFAULT_SCENARIO

pytestmark = pytest.mark.integration
SCEN = str(DEFAULT_SCENARIO)
DELAY_S = 0.02  # per message: ~50 a second, against the world's hundreds at realtime factor 2
BOUND_S = 5.0
OLD_FROM_S = 5.0  # sim s: the old world's clock when r1 starts


def robot_stats(session) -> dict | None:
    for reply in session.get("boxpush/default/stats/robot/r1", timeout=3.0):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
    return None


def test_a_robot_behind_a_killed_world_answers_the_new_one_at_once(tmp_path):
    f = LocalFleet(tmp_path, SCEN, ("r1",))

    def start_world():
        f.start("world", "world", "--scenario", SCEN, "--realtime-factor", "2",
                "--connect", f.ep)

    try:
        f.start_router()
        start_world()
        with open_session(make_config(connect=[f.ep], env={})) as session:
            w = Watch(session)

            def old_clock():
                with w.lock:
                    return w.clock and w.clock[-1][1] >= OLD_FROM_S

            # r1 joins the running world late: every stamp it sees of it is >= OLD_FROM_S, so
            # a pose stamped earlier is the new world's
            wait_for(old_clock, 120, f"the world's clock at {OLD_FROM_S} s", poll=0.2)
            f.p["robot-r1"] = f.procs.start(
                "robot-r1", [sys.executable, "-m", "fleet.cli", "robot", f.configs["r1"],
                             "--connect", f.ep],
                env=child_env(BOXPUSH_TEST_DELAY=f"r1={DELAY_S}"))
            wait_for(lambda: "running from start pose" in f.procs.log("robot-r1"), 120,
                     "r1 running")

            def behind():  # a backlog of the running world
                st = robot_stats(session)
                return st if st and st["queues"]["worker"] >= 1000 else None

            before = wait_for(behind, 60, "r1 with a backlog", poll=0.5)
            os.kill(f.p["world"].pid, signal.SIGKILL)
            f.p["world"].wait(5)
            time.sleep(1.0)
            n = len(f.procs.log("world"))
            start_world()
            t_up = wait_for(lambda: "world ready" in f.procs.log("world")[n:]
                            and time.monotonic(), 60, "the new world up", poll=0.02)

            def new_pose():  # stamped on the new world's timeline
                with w.lock:
                    return next((t for t, s in w.poses["r1"] if t > t_up and s < OLD_FROM_S),
                                None)

            t_pose = wait_for(new_pose, 60, "r1's first pose on the new world")
            after = wait_for(lambda: robot_stats(session), 10, "r1's stats")
            w.close()
        took = t_pose - t_up
        print(f"r1: {before['queues']['worker']} queued before the kill; its first pose on the "
              f"new world {took:.2f} s after it was up; {after['stale']} samples dropped")
        assert after["world_restarts"] == 1 and after["stale"] >= 300
        # none of the new world's samples refused for a queue full of the old one's
        assert after["rejected"].get("queue_full", 0) == before["rejected"].get("queue_full", 0)
        assert took <= BOUND_S, f"r1's first new-world pose {took:.2f} s after the world was up"
    finally:
        f.procs.stop_all()
