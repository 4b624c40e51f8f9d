"""`boxpush record` and `boxpush replay` as real processes against a real router; every file is
read back with the `mcap` library's StreamReader, never through the recorder's code."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter

import numpy as np
import pytest
from mcap.exceptions import EndOfFile
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from protocol import codec, keys
from protocol import messages as m
from protocol.session import MessagePublisher, make_config, open_session
from support import REPO, child_env, free_port, router_endpoint, wait_port

pytestmark = pytest.mark.integration


def read(path):
    """(schemas by id, channels by id, [(topic, log_time, data)], metadata, end) where end is
    None for a complete file, else the exception that ended the reading."""
    schemas, channels, messages, meta, end = {}, {}, [], {}, None
    with open(path, "rb") as f:
        try:
            for r in StreamReader(f).records:
                if isinstance(r, Schema):
                    schemas[r.id] = r
                elif isinstance(r, Channel):
                    channels[r.id] = r
                elif isinstance(r, Message):
                    messages.append((channels[r.channel_id].topic, r.log_time, r.data))
                elif isinstance(r, Metadata):
                    meta[r.name] = r.metadata
        except EndOfFile as e:
            end = e
    return schemas, channels, messages, meta, end


def wait_log(procs, name, text, timeout=30.0):
    deadline = time.monotonic() + timeout
    while text not in procs.log(name):
        if time.monotonic() > deadline:
            raise AssertionError(f"{name} never said {text!r}:\n{procs.log(name)[-2000:]}")
        time.sleep(0.05)


def start_recorder(procs, router, out, *args, name="record"):
    p = procs.boxpush(name, "record", str(out), "--connect", router, *args)
    wait_log(procs, name, "boxpush record: recording")
    return p


def pose(seq, t):
    P = np.diag([0.04, 0.01, 0.002])
    return m.RobotPose(stamp=t, seq=seq, source="r1", robot_id="r1",
                       pose=m.PoseCov(x=1.0 + 0.01 * seq, y=2.0, theta=0.3, covariance=P),
                       localisation="tracking")


def scan(seq, t):
    return m.Scan(stamp=t, seq=seq, source="world", robot_id="r1", frame_id="r1/laser",
                  mount=m.Pose2D(x=0.1, y=0.0, theta=0.0), angle_min_rad=-1.0,
                  angle_max_rad=1.0, angle_increment_rad=0.01, range_min_m=0.05,
                  range_max_m=8.0, ranges=np.full(201, 2.5, np.float32))


def publish(router, n_pose=40, n_scan=30, junk=()):
    """Publishes poses, scans and the ``junk`` payloads on r1's boxes key; returns what was
    put, in order, as (key, payload)."""
    put = []
    with open_session(make_config(connect=[router], env={})) as s:
        pp = MessagePublisher(s, keys.pose("default", "r1"), m.RobotPose)
        ps = MessagePublisher(s, keys.scan("default", "r1"), m.Scan)
        for i in range(max(n_pose, n_scan)):
            for pub, make, n in ((pp, pose, n_pose), (ps, scan, n_scan)):
                if i < n:
                    msg = make(pub.next_seq(), 0.1 * i)
                    payload = codec.encode(msg)
                    pub.put(msg, payload)
                    put.append((pub.key, payload))
        for j in junk:
            s.put(keys.boxes("default", "r1"), j)
            put.append((keys.boxes("default", "r1"), j))
        time.sleep(0.5)
    return put


def stop(p, sig=signal.SIGINT, timeout=20):
    p.send_signal(sig)
    return p.wait(timeout)


def test_channels_schemas_counts_and_malformed_payloads(procs, router, tmp_path):
    out = tmp_path / "run.mcap"
    rec = start_recorder(procs, router, out)
    rng = np.random.default_rng(5)
    junk = [rng.bytes(n) for n in (1, 17, 300)] + [b"\xa3abc", codec.encode(pose(0, 1.0))]
    put = publish(router, junk=junk)
    assert stop(rec) == 0, procs.log("record")
    summary = procs.log("record").strip().splitlines()[-1]
    assert "75 messages on 3 keys (5 malformed" in summary, summary

    schemas, channels, messages, meta, end = read(out)
    assert end is None  # closed cleanly: the summary section is there
    raw = {c.topic: c for c in channels.values() if not c.topic.startswith("/")}
    assert set(raw) == {keys.pose("default", "r1"), keys.scan("default", "r1"),
                        keys.boxes("default", "r1")}
    for topic, want in ((keys.pose("default", "r1"), "boxpush.RobotPose"),
                        (keys.scan("default", "r1"), "boxpush.Scan"),
                        (keys.boxes("default", "r1"), "boxpush.BoxObservations")):
        c = raw[topic]
        assert c.message_encoding == "msgpack"
        s = schemas[c.schema_id]
        assert (s.name, s.encoding) == (want, "jsonschema")
        assert json.loads(s.data)["title"] == want
    # Every payload, byte for byte, in the order published, on its key's channel; the log time
    # is the stamp (the junk: the newest stamp seen before it).
    got = [(t, d) for t, _, d in messages if not t.startswith("/")]
    assert got == put
    times = {d: lt for t, lt, d in messages}
    last_scan = [d for k, d in put if k == keys.scan("default", "r1")][-1]
    assert times[last_scan] == 2_900_000_000  # stamped 2.9 s
    junk_times = [lt for t, lt, d in messages if t == keys.boxes("default", "r1")]
    assert junk_times == [3_900_000_000] * 5  # the newest stamp: the last pose's
    # derived channels, protobuf with Foxglove's schemas
    derived = {c.topic: schemas[c.schema_id].name for c in channels.values()
               if c.topic.startswith("/")}
    assert derived == {"/robots/r1/pose": "foxglove.PoseInFrame",
                       "/robots/r1/covariance": "foxglove.SceneUpdate",
                       "/robots/r1/scan": "foxglove.LaserScan", "/tf": "foxglove.FrameTransform"}
    n = Counter(t for t, _, _ in messages)
    assert n["/robots/r1/pose"] == 40 and n["/robots/r1/scan"] == 30 and n["/tf"] == 70
    assert meta["boxpush"]["fleet"] == "default"
    assert meta["boxpush"]["keyexpr"] == "boxpush/default/**"
    assert json.loads(meta["boxpush.summary"]["by_schema"]) == {"boxpush.RobotPose": 40,
                                                              "boxpush.Scan": 30}
    assert json.loads(meta["boxpush.summary"]["malformed"]) == 5


def test_replay_puts_every_payload_on_its_key_with_the_live_encoding(procs, router, tmp_path):
    out = tmp_path / "run.mcap"
    rec = start_recorder(procs, router, out)
    put = publish(router, n_pose=20, n_scan=10, junk=[b"\x00junk"])
    assert stop(rec) == 0
    port = free_port()
    fresh = router_endpoint(port)
    procs.boxpush("router2", "router", "--listen", fresh)
    wait_port(port)
    heard = []
    with open_session(make_config(connect=[fresh], env={})) as s:
        sub = s.declare_subscriber("boxpush/**", lambda x: heard.append(
            (str(x.key_expr), x.payload.to_bytes(), str(x.encoding))))
        time.sleep(0.5)
        res = subprocess.run([sys.executable, "-m", "fleet.cli", "replay", str(out), "--rate",
                              "0", "--connect", fresh], capture_output=True, text=True,
                             timeout=60, cwd=REPO, env=child_env())
        deadline = time.monotonic() + 10
        while len(heard) < len(put) and time.monotonic() < deadline:
            time.sleep(0.05)
        sub.undeclare()
    assert res.returncode == 0, res.stderr
    assert "31 messages on 3 keys" in res.stdout, res.stdout
    assert [(k, p) for k, p, _ in heard] == put  # derived channels are not replayed
    enc = {k: e for k, _, e in heard}
    assert enc[keys.pose("default", "r1")] == "application/msgpack;boxpush.RobotPose"
    assert enc[keys.scan("default", "r1")] == "application/msgpack;boxpush.Scan"
    assert enc[keys.boxes("default", "r1")] == "application/msgpack;boxpush.BoxObservations"


def test_replay_is_paced_by_sim_time(procs, router, tmp_path):
    out = tmp_path / "run.mcap"
    rec = start_recorder(procs, router, out)
    publish(router, n_pose=31, n_scan=0)  # stamps 0 to 3 s
    assert stop(rec) == 0
    t0 = time.monotonic()
    res = subprocess.run([sys.executable, "-m", "fleet.cli", "replay", str(out), "--rate", "2",
                          "--keys", "boxpush/default/robots/*/pose", "--connect", router],
                         capture_output=True, text=True, timeout=60, cwd=REPO,
                         env=child_env())
    wall = time.monotonic() - t0
    assert res.returncode == 0, res.stderr
    assert "31 messages on 1 keys, sim 0.00-3.00 s" in res.stdout, res.stdout
    assert 1.5 <= wall < 6.0  # 3 sim s at twice sim speed, plus start-up


def test_a_killed_recorder_leaves_its_complete_chunks(procs, router, tmp_path):
    out = tmp_path / "killed.mcap"
    rec = start_recorder(procs, router, out, "--flush-interval", "0.3", "--chunk-mb", "0.05")
    n = 0
    with open_session(make_config(connect=[router], env={})) as s:
        ps = MessagePublisher(s, keys.scan("default", "r1"), m.Scan)
        t_end = time.monotonic() + 3.0
        while time.monotonic() < t_end:
            ps.put(scan(ps.next_seq(), 0.01 * n))
            n += 1
            time.sleep(0.002)
        os.kill(rec.pid, signal.SIGKILL)
        rec.wait(10)
    _, channels, messages, _, end = read(out)
    assert end is not None  # no summary: the file stops after its last complete chunk
    raw = [d for t, _, d in messages if t == keys.scan("default", "r1")]
    assert 0.5 * n < len(raw) <= n, (len(raw), n)
    seqs = [codec.decode(d).seq for d in raw]
    assert seqs == list(range(len(raw)))  # the first len(raw), complete and in order
    res = subprocess.run([sys.executable, "-m", "fleet.cli", "replay", str(out), "--rate", "0",
                          "--connect", router], capture_output=True, text=True, timeout=60,
                         cwd=REPO, env=child_env())
    assert res.returncode == 0, res.stderr
    assert f"{len(raw)} messages on 1 keys" in res.stdout, res.stdout
    assert "the file ends early" in res.stdout


def test_a_full_disk_is_a_clear_error_within_seconds(procs, router):
    t0 = time.monotonic()
    p = procs.boxpush("record", "record", "/dev/full", "--overwrite", "--connect", router)
    with open_session(make_config(connect=[router], env={})) as s:
        ps = MessagePublisher(s, keys.scan("default", "r1"), m.Scan)
        while p.poll() is None and time.monotonic() - t0 < 20:
            ps.put(scan(ps.next_seq(), 0.1))
            time.sleep(0.01)
    assert p.wait(20) == 1
    assert time.monotonic() - t0 < 15
    log = procs.log("record")
    assert "writing /dev/full failed" in log and "Traceback" not in log, log[-2000:]


def test_bad_outputs_are_refused_before_anything_starts(tmp_path):
    def record(*args):
        return subprocess.run([sys.executable, "-m", "fleet.cli", "record", *args,
                               "--connect", "tcp/127.0.0.1:9", "--connect-timeout", "0"],
                              capture_output=True, text=True, timeout=30, cwd=REPO,
                              env=child_env())

    res = record(str(tmp_path / "no" / "such" / "dir.mcap"))
    assert res.returncode == 2 and "no directory" in res.stderr, res.stderr
    (tmp_path / "there.mcap").write_bytes(b"x")
    res = record(str(tmp_path / "there.mcap"))
    assert res.returncode == 2 and "exists (pass --overwrite" in res.stderr, res.stderr
    res = record(str(tmp_path / "a.mcap"), "--keys", "boxpush/**", "--keys", "boxpush/default/**")
    assert res.returncode == 2 and "overlap" in res.stderr, res.stderr
    (tmp_path / "not.mcap").write_bytes(b"definitely not an mcap file")
    res = subprocess.run([sys.executable, "-m", "fleet.cli", "replay", str(tmp_path / "not.mcap"),
                          "--connect", "tcp/127.0.0.1:9", "--connect-timeout", "0"],
                         capture_output=True, text=True, timeout=30, cwd=REPO, env=child_env())
    assert res.returncode == 2 and "not an MCAP file" in res.stderr, res.stderr
    assert "Traceback" not in res.stderr
