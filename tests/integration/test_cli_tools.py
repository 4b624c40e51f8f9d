"""`boxpush watch` and `boxpush map` against real processes."""

from __future__ import annotations

import json
import os
import pty
import subprocess
import sys
import time

import numpy as np
import pytest

from protocol import keys
from protocol import messages as m
from protocol.session import MessagePublisher, make_config, open_session
from support import REPO, child_env

pytestmark = pytest.mark.integration


def boxpush(*args, timeout=30):
    return subprocess.run([sys.executable, "-m", "fleet.cli", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=REPO, env=child_env())


def observation(rid, seq, x):
    P = np.diag([1e-4, 1e-4, 1e-4])
    pc = m.PoseCov.from_arrays([x, 2.0, 0.3], P)
    robot = m.PoseCov.from_arrays([0.0, 0.0, 0.0], P)
    obs = m.BoxObservation(pose=pc, relative=pc, robot_pose=robot, face="red", n_faces=2,
                           n_points=40, residual_m=0.01, method="rect-ml")
    return m.BoxObservations(stamp=1.0 + seq, seq=seq, source=rid, robot_id=rid,
                             observations=[obs])


def test_map_answers_with_the_fused_box(procs, router, tmp_path):
    procs.boxpush("coordinator", "coordinator", "--state-dir", str(tmp_path / "state"),
                  "--connect", router)
    with open_session(make_config(connect=[router], env={})) as s:
        pubs = {r: MessagePublisher(s, keys.boxes("default", r), m.BoxObservations)
                for r in ("r1", "r2")}
        deadline = time.monotonic() + 20
        while not all(p.matched for p in pubs.values()) and time.monotonic() < deadline:
            time.sleep(0.05)
        for i in range(3):
            for r, p in pubs.items():
                p.put(observation(r, i, 3.0 + 0.001 * i))
            time.sleep(0.1)
    deadline = time.monotonic() + 30
    while True:  # until the coordinator has fused all six
        res = boxpush("map", "--json", "--connect", router)
        assert res.returncode == 0, res.stderr
        bm = json.loads(res.stdout)
        if (bm["boxes"] and bm["boxes"][0]["n_observations"] >= 6) or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    assert bm["schema"] == "boxpush.BoxMap"
    [box] = bm["boxes"]
    assert box["state"] == "confirmed" and set(box["robots"]) == {"r1", "r2"}
    assert abs(box["pose"]["x"] - 3.0) < 0.01 and abs(box["pose"]["y"] - 2.0) < 0.01
    table = boxpush("map", "--connect", router)
    assert table.returncode == 0 and "confirmed" in table.stdout


def test_map_without_a_coordinator_fails_in_one_line(router):
    res = boxpush("map", "--connect", router, "--timeout", "1")
    assert res.returncode == 1
    assert "no map" in res.stderr and "Traceback" not in res.stderr


def test_watch_prints_decoded_messages(procs, router):
    watch = subprocess.Popen(
        [sys.executable, "-m", "fleet.cli", "watch", "--connect", router, "--count", "3"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO, env=child_env())
    try:
        procs.start("pub", [sys.executable, str(REPO / "tests" / "peer.py"), "pub", router,
                            keys.pose("default", "r1"), "200"])
        out, err = watch.communicate(timeout=30)
    finally:
        if watch.poll() is None:
            watch.kill()
    assert watch.returncode == 0, err
    lines = [x for x in out.splitlines() if "RobotPose" in x]
    assert len(lines) == 3 and "boxpush/default/robots/r1/pose" in lines[0]
    assert "y=   2.000" in lines[0] and "th=   28.6deg" in lines[0]


def test_watch_ends_quietly_when_its_reader_goes(procs, router):
    watch = subprocess.Popen(
        [sys.executable, "-m", "fleet.cli", "watch", "--connect", router],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO, env=child_env())
    try:
        procs.start("pub", [sys.executable, str(REPO / "tests" / "peer.py"), "pub", router,
                            keys.pose("default", "r1"), "400"])
        assert "RobotPose" in watch.stdout.readline()
        watch.stdout.close()  # like `| head -1`
        assert watch.wait(15) == 0
        assert "Traceback" not in watch.stderr.read()
    finally:
        if watch.poll() is None:
            watch.kill()


def test_watch_poses_shows_each_robots_localisation_and_sigmas(procs, router):
    # peer.py's covariance is diag(0.01, 0.04, 0.0025): 0.2 m along y, 0.05 rad = 2.86 deg
    want = "tracking       \u00b10.200 m \u00b12.86 deg"
    watch = subprocess.Popen(
        [sys.executable, "-m", "fleet.cli", "watch", "--poses", "--connect", router,
         "--count", "3"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, encoding="utf-8", cwd=REPO,
        env=child_env())
    try:
        procs.start("pub", [sys.executable, str(REPO / "tests" / "peer.py"), "pub", router,
                            keys.pose("default", "r1"), "200", "tracking"])
        out, err = watch.communicate(timeout=30)
    finally:
        if watch.poll() is None:
            watch.kill()
    assert watch.returncode == 0, err
    lines = out.splitlines()
    assert len(lines) == 3 and all("RobotPose" in x and want in x for x in lines), out


def test_watch_poses_table_on_a_terminal(procs, router):
    master, slave = pty.openpty()
    watch = subprocess.Popen(
        [sys.executable, "-m", "fleet.cli", "watch", "--poses", "--connect", router,
         "--count", "3"],
        stdout=slave, stderr=subprocess.PIPE, cwd=REPO, env=child_env())
    os.close(slave)
    try:
        procs.start("pub", [sys.executable, str(REPO / "tests" / "peer.py"), "pub", router,
                            keys.pose("default", "r1"), "200", "lost"])
        assert watch.wait(30) == 0, watch.stderr.read()
        out = b""
        while True:
            try:
                chunk = os.read(master, 4096)
            except OSError:  # the terminal closed with the process
                break
            if not chunk:
                break
            out += chunk
    finally:
        os.close(master)
        if watch.poll() is None:
            watch.kill()
    table = out.decode("utf-8").split("\x1b[2J\x1b[H")[-1]  # the last redraw
    [row] = table.splitlines()
    assert row.startswith("r1     t=") and "y=   2.000" in row, row
    assert "lost           \u00b10.200 m \u00b12.86 deg" in row, row
