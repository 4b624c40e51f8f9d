"""`boxpush view --foxglove` against a real fleet, checked from the outside by a client that
speaks the Foxglove WebSocket protocol (tests/foxglove_client.py) and decodes the messages with
Foxglove's own protobuf classes: the channels a recording carries, and in them what the fleet
publishes on Zenoh (a robot's pose at its stamp, the coordinator's boxes, a camera frame)."""

from __future__ import annotations

import logging
import threading
import time

import cv2
import numpy as np
import pytest

from fleet.mapquery import query_map
from foxglove_client import first_messages
from protocol import keys
from protocol import messages as m
from protocol.session import ErrorCounter, make_config, open_session, subscribe
from support import REPO, end_fleet_children, free_port, wait_port

pytestmark = pytest.mark.integration

SCENARIO = REPO / "scenarios" / "default.toml"
SCHEMAS = {"/robots/r1/pose": "foxglove.PoseInFrame", "/robots/r1/scan": "foxglove.LaserScan",
           "/robots/r1/camera": "foxglove.CompressedImage",
           "/robots/r1/covariance": "foxglove.SceneUpdate", "/map/boxes": "foxglove.SceneUpdate",
           "/tf": "foxglove.FrameTransform", "/truth": "foxglove.SceneUpdate"}


@pytest.fixture
def fleet_with_foxglove(procs, tmp_path):
    zport, hport, fport = free_port(), free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    procs.boxpush("fleet", "fleet", "--port", str(zport), "--scenario", str(SCENARIO),
                  "--realtime-factor", "1", "--log-dir", str(tmp_path / "fleet-logs"))
    wait_port(zport, 20)
    view = procs.boxpush("view", "view", "--connect", endpoint, "--http", f"127.0.0.1:{hport}",
                         "--foxglove", f"127.0.0.1:{fport}", "--scenario", str(SCENARIO))
    wait_port(fport, 20)
    try:
        yield endpoint, f"ws://127.0.0.1:{fport}", view
    finally:
        procs.stop_all()
        left = end_fleet_children(zport)
        assert not left, f"the fleet left children behind: {left}"


class Poses:
    def __init__(self, session) -> None:
        self.lock = threading.Lock()
        self.seen: list[m.RobotPose] = []
        self.errors = ErrorCounter(logging.getLogger("test"))
        self.sub = subscribe(session, keys.pose("default", "r1"), m.RobotPose, self._on,
                             self.errors)

    def _on(self, msg: m.RobotPose, _key: str) -> None:
        with self.lock:
            self.seen.append(msg)

    def at(self, stamp_ns: int) -> list[m.RobotPose]:
        with self.lock:
            return [p for p in self.seen if abs(round(p.stamp * 1e9) - stamp_ns) < 1000]


def test_foxglove_clients_see_the_recorded_channels_live(fleet_with_foxglove, procs):
    endpoint, url, view = fleet_with_foxglove
    with open_session(make_config(connect=[endpoint], env={})) as session:
        poses = Poses(session)
        deadline = time.monotonic() + 90
        bm = None
        while time.monotonic() < deadline:  # wait for a confirmed box, so /map/boxes has one
            bm = query_map(session, "default", 2.0)
            if bm is not None and any(b.state == "confirmed" for b in bm.boxes):
                break
            time.sleep(0.5)
        assert bm is not None and bm.boxes, bm
        got = first_messages(url, list(SCHEMAS), timeout_s=30)
        bm_after = query_map(session, "default", 2.0)
        poses.sub.undeclare()
    msgs = got["messages"]
    assert set(msgs) == set(SCHEMAS), (sorted(got["channels"]), sorted(msgs))
    for topic, schema in SCHEMAS.items():
        advert = got["channels"][topic]
        assert (advert["encoding"], advert["schemaName"]) == ("protobuf", schema), advert

    # A pose is one r1 published, at its sim stamp, in the map frame; log time = sim time.
    _, log_time, pose = msgs["/robots/r1/pose"]
    stamp_ns = pose.timestamp.seconds * 10**9 + pose.timestamp.nanos
    assert log_time == stamp_ns and pose.frame_id == "map"
    same = poses.at(stamp_ns)
    assert same, f"no RobotPose of r1 stamped {stamp_ns} ns on Zenoh"
    p = same[0].pose
    assert abs(pose.pose.position.x - p.x) < 1e-6 and abs(pose.pose.position.y - p.y) < 1e-6
    yaw = 2 * np.arctan2(pose.pose.orientation.z, pose.pose.orientation.w)
    assert abs(np.remainder(yaw - p.theta + np.pi, 2 * np.pi) - np.pi) < 1e-6

    # The map's boxes are the coordinator's (entities box/<id>), sent to a client that
    # subscribed after the map last changed too (the newest map is logged again for it).
    _, _, scene = msgs["/map/boxes"]
    shown = {e.id.split("/", 1)[1] for e in scene.entities}
    wanted = [{b.box_id for b in x.boxes} for x in (bm, bm_after) if x is not None]
    assert shown in wanted, (shown, wanted)

    # The camera frame is a JPEG of the camera's size; the scan has the laser's 361 beams.
    _, _, image = msgs["/robots/r1/camera"]
    assert image.format == "jpeg" and image.frame_id == "r1/camera"
    img = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None and img.shape == (240, 320, 3) and img.std() > 5
    _, _, scan = msgs["/robots/r1/scan"]
    assert len(scan.ranges) == 361 and scan.frame_id == "r1/laser"
    assert np.isfinite(np.array(scan.ranges)).sum() > 20

    assert view.poll() is None, procs.log("view")
    assert procs.stop(view) == 0, procs.log("view")
    log = procs.log("view")
    assert "Traceback" not in log, log
