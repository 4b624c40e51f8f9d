"""`boxpush world` as a real process: sensors over Zenoh to a separate subscriber process,
commands that move a robot, malformed commands that change nothing, pictures without Zenoh."""

from __future__ import annotations

import json
import re
import sys
import time
from pathlib import Path

import cv2
import pytest

from support import child_env

PROBE = Path(__file__).with_name("world_probe.py")


def wait_for(procs, name: str, text: str, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if text in procs.log(name):
            return
        time.sleep(0.05)
    raise AssertionError(f"{name} never printed {text!r}; log:\n{procs.log(name)}")


@pytest.mark.integration
def test_subscriber_process_gets_scans_and_frames_and_bad_commands_do_not_stop_the_world(
        procs, router, tmp_path):
    world = procs.boxpush("world", "world", "--connect", router, "--realtime-factor", "2")
    wait_for(procs, "world", "world ready")
    out = tmp_path / "probe.json"
    probe = procs.start("probe", [sys.executable, str(PROBE), router, str(out), "3.0"],
                        env=child_env())
    assert probe.wait(30) == 0, procs.log("probe")
    summary = json.loads(out.read_text())
    got = summary["got"]
    assert summary["errors"] == []
    scans, frames = got["scan"], got["camera"]
    assert len(scans) >= 20 and len(frames) >= 20
    assert all(s["n"] == 361 and s["frame"] == "r1/laser" for s in scans)
    seqs = [s["seq"] for s in scans]
    assert seqs == sorted(seqs)
    assert all(f["shape"] == [240, 320, 3] for f in frames)
    assert frames[0]["encoding"] == "application/msgpack;boxpush.CameraFrame"
    assert len(got["encoders"]) >= 5 * len(scans) - 10
    truth = got["truth"]
    assert truth[0]["boxes"] == ["b1", "b2", "b3", "b4"]
    moved = truth[-1]["r1"][0] - truth[0]["r1"][0]
    assert moved > 0.5  # r1 drove forward on the probe's commands (about 0.3 m/s x 6 sim s)
    # the clock kept running after the malformed commands
    bad_at = summary["bad_sent_at"]
    assert bad_at is not None and got["clock"][-1]["stamp"] > bad_at + 1.0
    assert world.poll() is None
    assert procs.stop(world) == 0
    log = procs.log("world")
    assert "world stopped" in log
    stats = re.findall(r"frames (\d+) \(skipped (\d+)\).*rejected (.*)", log)[-1]
    assert int(stats[0]) > 0 and int(stats[1]) > 0  # r2 and r3 cameras had no subscriber
    for kind in ("boxpush.WheelCommand", "cmd-robot-mismatch", "cmd-unknown-robot"):
        assert kind in stats[2]


@pytest.mark.integration
def test_snapshot_and_camera_png_render_and_exit_without_zenoh(procs, tmp_path):
    snap, cam = tmp_path / "world.png", tmp_path / "r2.png"
    p = procs.boxpush("pics", "world", "--snapshot", str(snap), "--camera-png", f"r2={cam}",
                      "--connect", "tcp/127.0.0.1:9")  # nothing listens there: not used
    assert p.wait(30) == 0, procs.log("pics")
    img = cv2.imread(str(snap))
    assert img.shape == (8 * 80 + 48, 10 * 80 + 48, 3)
    assert cv2.imread(str(cam)).shape == (240, 320, 3)


@pytest.mark.integration
def test_bad_scenario_exits_with_the_field_named(procs, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[robots]]\nid = "r1"\npose = [1.0, 1.0, 0.0]\n[robots.laser]\nrate_hz = 99.0\n')
    p = procs.boxpush("bad", "world", "--scenario", str(bad), "--snapshot", str(tmp_path / "x.png"))
    assert p.wait(30) == 2
    assert "robots[0].laser.rate_hz" in procs.log("bad")
