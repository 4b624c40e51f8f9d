"""`boxpush view`: its options, and bad input as one clear line (no traceback, no router)."""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys

import pytest

from support import REPO, child_env
from viewer.view import StateSink, host_port
from viewer.state import FleetState

from view_msgs import fused


def boxpush(*args, timeout=30):
    return subprocess.run([sys.executable, "-m", "fleet.cli", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=REPO, env=child_env())


@pytest.mark.parametrize("text, want", [("127.0.0.1:8765", ("127.0.0.1", 8765)),
                                        ("0.0.0.0:80", ("0.0.0.0", 80)),
                                        ("[::1]:9000", ("::1", 9000)),
                                        ("localhost:0", ("localhost", 0))])
def test_host_port(text, want):
    assert host_port(text) == want


@pytest.mark.parametrize("text", ["8765", "127.0.0.1", ":8765", "127.0.0.1:http",
                                  "127.0.0.1:70000", "127.0.0.1:-1"])
def test_host_port_refuses(text):
    with pytest.raises(argparse.ArgumentTypeError, match="HOST:PORT"):
        host_port(text)


def test_the_state_sink_retires_a_box_on_its_delete():
    state = FleetState("default")
    sink = StateSink(state)
    sink.on_message(fused("m1"), "boxpush/default/map/boxes/m1")
    sink.on_delete("boxpush/default/map/boxes/m2")  # not there: nothing happens
    sink.on_delete("not a boxpush key")
    assert state.title() == "boxpush default: 0 robots, 1 boxes"
    sink.on_delete("boxpush/default/map/boxes/m1")
    assert state.title() == "boxpush default: 0 robots, 0 boxes"
    sink.on_rejected("boxpush/default/map", "boxpush.BoxMap", ValueError("bad"))
    assert state.snapshot()["counts"]["rejected_by_kind"] == {"boxpush.BoxMap": 1}


def test_help_lists_the_options():
    res = boxpush("view", "--help")
    assert res.returncode == 0
    for opt in ("--http", "--foxglove", "--scenario", "--connect", "--fleet"):
        assert opt in res.stdout
    assert "127.0.0.1:8765" in res.stdout and "127.0.0.1:8766" in res.stdout


def test_a_bad_http_value_is_one_clear_line():
    res = boxpush("view", "--http", "nowhere")
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "--http: expected HOST:PORT" in res.stderr


def test_an_unknown_scenario_is_one_clear_line(tmp_path):
    res = boxpush("view", "--scenario", str(tmp_path / "nope.toml"))
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "boxpush view: scenario" in res.stderr and "nope.toml" in res.stderr


def test_a_port_in_use_is_one_clear_line():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        res = boxpush("view", "--http", f"127.0.0.1:{port}", "--connect", "tcp/127.0.0.1:9",
                      "--connect-timeout", "0")
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert f"cannot serve on 127.0.0.1:{port}" in res.stderr


def test_no_router_is_one_clear_line():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    res = boxpush("view", "--http", "127.0.0.1:0", "--connect", f"tcp/127.0.0.1:{port}",
                  "--connect-timeout", "0")
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "cannot open a zenoh session" in res.stderr
