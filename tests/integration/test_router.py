"""A real router and two client processes exchange messages on 127.0.0.1."""

from __future__ import annotations

import json
import os
import signal
import sys
import time

import pytest

from support import REPO, free_port, wait_port

pytestmark = pytest.mark.integration

PEER = str(REPO / "tests" / "peer.py")


def _wait_line(path, text, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors="replace"):
            return
        time.sleep(0.05)
    raise TimeoutError(f"{text!r} not in {path} after {timeout} s")


def test_two_clients_exchange_a_message_through_the_router(procs, router):
    key = "boxpush/default/robots/r1/pose"
    sub = procs.start("sub", [sys.executable, PEER, "sub", router, key, "3"])
    _wait_line(procs.log_dir / "sub.log", "subscribed", 20)
    pub = procs.start("pub", [sys.executable, PEER, "pub", router, key, "50"])
    assert sub.wait(30) == 0, procs.log("sub")
    lines = [json.loads(x) for x in procs.log("sub").splitlines() if x.startswith("{")]
    assert len(lines) == 3
    assert all(x["key"] == key and x["schema"] == "boxpush.RobotPose" for x in lines)
    assert [x["seq"] for x in lines] == sorted(x["seq"] for x in lines)
    assert lines[0]["encoding"] == "application/msgpack;boxpush.RobotPose"
    assert pub.wait(30) == 0, procs.log("pub")


def test_router_stops_cleanly_on_sigterm_within_one_second(procs):
    port = free_port()
    p = procs.boxpush("router2", "router", "--listen", f"tcp/127.0.0.1:{port}")
    wait_port(port)
    time.sleep(0.3)
    t0 = time.monotonic()
    os.kill(p.pid, signal.SIGTERM)
    rc = p.wait(5)
    elapsed = time.monotonic() - t0
    assert rc == 0, procs.log("router2")
    assert elapsed < 1.0, f"router took {elapsed:.2f} s to stop"


def test_client_started_before_its_router_waits_for_it(procs):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    key = "boxpush/default/robots/r9/pose"
    sub = procs.start("early-sub", [sys.executable, PEER, "sub", endpoint, key, "1"])
    time.sleep(1.5)
    assert sub.poll() is None, "the client gave up before its router started"
    procs.boxpush("late-router", "router", "--listen", endpoint)
    wait_port(port)
    _wait_line(procs.log_dir / "early-sub.log", "subscribed", 20)
    procs.start("pub", [sys.executable, PEER, "pub", endpoint, key, "50"])
    assert sub.wait(30) == 0, procs.log("early-sub")
