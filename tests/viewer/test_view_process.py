"""`boxpush view` as a process on a real router: what it reads reaches /snapshot.json, payloads
that do not decode are counted and change nothing, a map box's delete retires it, and SIGINT
stops it cleanly."""

from __future__ import annotations

import json
import signal
import time
import urllib.request

import pytest

from protocol import codec, keys
from protocol import messages as m
from protocol.session import MessagePublisher, make_config, open_session
from support import free_port, wait_port

from view_msgs import fused, pose_msg

pytestmark = pytest.mark.integration


def snapshot(port: int) -> dict:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/snapshot.json", timeout=5) as r:
        return json.loads(r.read())


def wait_snapshot(port: int, ok, timeout_s: float = 15.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        snap = snapshot(port)
        if ok(snap) or time.monotonic() > deadline:
            return snap
        time.sleep(0.1)


def test_the_view_takes_good_payloads_counts_bad_ones_and_stops_on_sigint(procs, router):
    hport = free_port()
    view = procs.boxpush("view", "view", "--connect", router, "--http", f"127.0.0.1:{hport}")
    wait_port(hport, 20)
    with open_session(make_config(connect=[router], env={})) as s:
        pose_pub = MessagePublisher(s, keys.pose("default", "r1"), m.RobotPose)
        deadline = time.monotonic() + 20
        while not pose_pub.matched and time.monotonic() < deadline:
            time.sleep(0.05)
        assert pose_pub.matched, procs.log("view")
        s.put(keys.pose("default", "r1"), b"\x93not a map")  # malformed msgpack
        s.put(keys.pose("default", "r1"), codec.encode(fused("m1")))  # another schema
        s.put(keys.pose("default", "r2"), codec.encode(pose_msg("r2"))[:-3])  # truncated
        pose_pub.put(pose_msg("r1", stamp=2.0, x=1.5, y=2.5, theta=0.25))
        s.put(keys.map_box("default", "m1"), codec.encode(fused("m1", stamp=3.0, x=4.0)))
        snap = wait_snapshot(hport, lambda d: d["robots"] and d["boxes"]
                             and d["counts"]["rejected"] >= 3)
        assert snap["title"] == "boxpush default: 1 robots, 1 boxes", snap
        [r] = snap["robots"]
        assert (r["id"], r["x"], r["y"], r["theta"]) == ("r1", 1.5, 2.5, 0.25)
        assert snap["boxes"][0]["x"] == 4.0
        assert snap["counts"]["rejected_by_kind"] == {"boxpush.RobotPose": 3}
        s.delete(keys.map_box("default", "m1"))  # the coordinator retired m1
        snap = wait_snapshot(hport, lambda d: not d["boxes"])
        assert snap["title"] == "boxpush default: 1 robots, 0 boxes"
        pose_pub.undeclare()
    assert view.poll() is None, procs.log("view")
    view.send_signal(signal.SIGINT)
    assert view.wait(10) == 0, procs.log("view")
    log = procs.log("view")
    assert "stopped (3 payloads rejected)" in log and "Traceback" not in log, log
    with pytest.raises(OSError):
        snapshot(hport)  # the page is gone with it
