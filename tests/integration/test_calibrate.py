"""`boxpush calibrate` against a running world: the label colours learnt from its camera frames
track the labels in the frames that follow."""

from __future__ import annotations

import math
import subprocess
import sys
import logging
import threading

from protocol import keys
from protocol import messages as m
from protocol.session import ErrorCounter, make_config, open_session, subscribe
from robots import label_calibration
from support import REPO, child_env
from world_sim.scenario import SCENARIO_DIR, load

SCEN = SCENARIO_DIR / "calibration.toml"


def test_calibrate_from_a_running_world_then_track_its_labels(procs, router, tmp_path):
    sc = load(SCEN)
    procs.boxpush("world", "world", "--scenario", str(SCEN), "--connect", router)
    out = tmp_path / "labels.toml"
    colours = [b.faces[0] for b in sc.boxes]
    res = subprocess.run([sys.executable, "-m", "fleet.cli", "calibrate", "--connect", router,
                          "--frames", "12", "--expect", ",".join(colours), "-o", str(out)],
                         capture_output=True, text=True, timeout=90, cwd=REPO, env=child_env())
    assert res.returncode == 0, res.stderr
    cal = label_calibration.load(out)
    assert cal.frames == 12 and sorted(c.name for c in cal.colours) == sorted(colours)
    detector = cal.detector()

    frames: list[m.CameraFrame] = []
    got = threading.Event()

    def keep(msg, _key):
        frames.append(msg)
        got.set()

    with open_session(make_config(connect=[router], env={})) as session:
        sub = subscribe(session, keys.camera("default", "cam"), m.CameraFrame, keep,
                        ErrorCounter(logging.getLogger("test")))
        assert got.wait(30), "no camera frame"
        sub.undeclare()
    frame = frames[0]
    cam = sc.robot("cam")
    cx0 = cam.start_pose[0] + cam.camera_mount[0]
    blobs = {b.colour: b for b in detector.detect(frame.image, fx=frame.fx, cx=frame.cx)}
    assert set(blobs) == set(colours)
    for b in sc.boxes:  # each label where its face centre is, seen from the camera
        face_x = b.pose[0] - 0.5 * b.length_m
        want = math.atan2(b.pose[1] - cam.start_pose[1], face_x - cx0)
        assert abs(blobs[b.faces[0]].bearing_rad - want) < 0.01, b.box_id


def test_calibrate_without_a_world_says_so(router):
    res = subprocess.run([sys.executable, "-m", "fleet.cli", "calibrate", "--connect", router,
                          "--timeout", "2"], capture_output=True, text=True, timeout=60,
                         cwd=REPO, env=child_env())
    assert res.returncode == 2 and "no camera frame" in res.stderr
