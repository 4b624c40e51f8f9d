"""The coordinator process over Zenoh: publications, query answers, liveliness, bad payloads,
clean stop, and a restart after SIGKILL that resumes the same box ids and poses."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest
import zenoh

from bench.synthetic import batch, observation
from protocol import codec, keys
from protocol import frames as F
from protocol import messages as msgs
from protocol.session import MessagePublisher, make_config, open_session

pytestmark = pytest.mark.integration

FLEET = "ctest"
BOXES = {"A": np.array([3.0, 1.0, 0.4]), "B": np.array([3.2, 1.6, 0.4]), "C": np.array([-4.0, 2.0, 1.0])}
ROBOTS = {"r1": np.array([0.0, 0.0, 0.3]), "r2": np.array([6.0, 2.0, 3.0])}


def _wait_log(procs, name, text, timeout=20.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if text in procs.log(name):
            return
        time.sleep(0.05)
    raise AssertionError(f"{text!r} not in the {name} log:\n{procs.log(name)}")


def _start(procs, router, state_dir, name):
    p = procs.boxpush(name, "coordinator", "--connect", router, "--fleet", FLEET, "--state-dir",
                      str(state_dir), "--save-interval", "0.1", "--map-interval", "0.05")
    _wait_log(procs, name, "coordinator ready")
    return p


def _scan(rid, stamp, boxes, seq):
    robot = ROBOTS[rid]
    P_r = np.diag([0.02**2, 0.02**2, 0.01**2])
    R = np.diag([0.005**2, 0.005**2, 0.003**2])
    obs = [observation(robot, P_r, F.relative(robot, BOXES[b]), R, face="red") for b in boxes]
    return batch(rid, stamp, obs, seq)


def _publish(session, rid, scans):
    pub = MessagePublisher(session, keys.boxes(FLEET, rid), msgs.BoxObservations)
    deadline = time.monotonic() + 10
    while not pub.matched and time.monotonic() < deadline:
        time.sleep(0.05)
    for stamp, boxes in scans:
        pub.put(_scan(rid, stamp, boxes, pub.next_seq()))
        time.sleep(0.02)
    return pub


def _get(session, key, timeout=2.0):
    ok, err = [], []
    for reply in session.get(key, timeout=timeout):
        if reply.ok is not None:
            ok.append((str(reply.ok.key_expr), codec.decode(reply.ok.payload.to_bytes())))
        else:
            err.append(reply.err.payload.to_string())
    return ok, err


def _map_until(session, pred, timeout=15.0) -> msgs.BoxMap:
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        ok, _ = _get(session, keys.map_(FLEET), timeout=1.0)
        if ok:
            last = ok[0][1]
            if pred(last):
                return last
        time.sleep(0.1)
    raise AssertionError(f"map never satisfied the condition; last: {last}")


def _confirmed(bm):
    return {b.box_id: b for b in bm.boxes if b.state == "confirmed"}


def test_map_queries_liveliness_and_bad_payloads(procs, router, tmp_path):
    p = _start(procs, router, tmp_path / "state", "coord")
    heard: list[tuple[str, str]] = []
    lock = threading.Lock()

    def on_sample(s: zenoh.Sample) -> None:
        with lock:
            heard.append((str(s.key_expr), str(s.kind)))

    with open_session(make_config(connect=[router], env={})) as s:
        s.declare_subscriber(keys.everything(FLEET).replace("/**", "/map/**"), on_sample)
        t1 = s.liveliness().declare_token(keys.alive(FLEET, "robot", "r1"))
        t2 = s.liveliness().declare_token(keys.alive(FLEET, "robot", "r2"))
        # Bad input first: it must be counted, not fatal.
        s.put(keys.boxes(FLEET, "r1"), b"\x93not a boxpush payload")
        s.put(keys.boxes(FLEET, "r2"), codec.encode(_scan("r1", 0.1, ["A"], 0)))  # wrong robot
        _publish(s, "r1", [(0.5 * k, ["A", "B"]) for k in range(1, 4)])
        _publish(s, "r2", [(2.0 + 0.5 * k, ["A"]) for k in range(3)])
        bm = _map_until(s, lambda m: len(_confirmed(m)) == 2 and m.robots_alive == ("r1", "r2"))
        boxes = _confirmed(bm)
        by_truth = {}
        for b in boxes.values():
            name = min(BOXES, key=lambda n: np.hypot(b.pose.x - BOXES[n][0], b.pose.y - BOXES[n][1]))
            by_truth[name] = b
            assert np.hypot(b.pose.x - BOXES[name][0], b.pose.y - BOXES[name][1]) < 0.05
        assert set(by_truth) == {"A", "B"}
        assert by_truth["A"].robots == ("r1", "r2") and by_truth["A"].n_observations == 6
        assert by_truth["B"].robots == ("r1",) and by_truth["B"].faces == ("red",)
        assert bm.stamp == pytest.approx(3.0) and bm.source == "coordinator"

        bid = by_truth["A"].box_id
        ok, err = _get(s, keys.map_box(FLEET, bid))
        assert not err and len(ok) == 1
        assert ok[0][0] == keys.map_box(FLEET, bid) and ok[0][1].box_id == bid
        assert isinstance(ok[0][1], msgs.FusedBox) and ok[0][1].state == "confirmed"
        ok, err = _get(s, keys.all_map_boxes(FLEET))
        assert sorted(m.box_id for _, m in ok) == sorted(boxes)
        ok, err = _get(s, keys.map_box(FLEET, "m999"))
        assert not ok and err and "unknown box" in err[0]

        t2.undeclare()
        bm = _map_until(s, lambda m: m.robots_gone == ("r2",))
        assert bm.robots_alive == ("r1",)
        with lock:
            got = list(heard)
        assert (keys.map_(FLEET), "SampleKind.PUT") in got
        assert any(k == keys.map_box(FLEET, bid) for k, _ in got)
        t1.undeclare()
    assert p.poll() is None, procs.log("coord")
    assert "rejected payload on boxpush.BoxObservations" in procs.log("coord")
    os.kill(p.pid, signal.SIGTERM)
    assert p.wait(10) == 0, procs.log("coord")
    log = procs.log("coord")
    assert "rejected {'boxpush.BoxObservations': 1, 'robot_id': 1}" in log
    assert "coordinator stopped" in log


def test_restart_after_sigkill_resumes_ids_and_poses(procs, router, tmp_path):
    state = tmp_path / "state"
    p = _start(procs, router, state, "coord1")
    with open_session(make_config(connect=[router], env={})) as s:
        _publish(s, "r1", [(0.5 * k, ["A", "B"]) for k in range(1, 5)])
        before = _confirmed(_map_until(s, lambda m: len(_confirmed(m)) == 2))
        time.sleep(0.5)  # pose-only changes are saved within --save-interval 0.1 s
    os.kill(p.pid, signal.SIGKILL)
    p.wait(10)

    _start(procs, router, state, "coord2")
    with open_session(make_config(connect=[router], env={})) as s:
        after = _confirmed(_map_until(s, lambda m: len(_confirmed(m)) == 2))
        assert set(after) == set(before)
        for i, b in before.items():
            a = after[i]
            assert (a.pose.x, a.pose.y, a.pose.theta) == (b.pose.x, b.pose.y, b.pose.theta)
            np.testing.assert_array_equal(a.pose.covariance, b.pose.covariance)
            assert a.n_observations == b.n_observations and a.robots == b.robots
        # The resumed map keeps fusing into the same ids, and a new box gets a new id.
        _publish(s, "r1", [(5.0 + 0.5 * k, ["A", "B", "C"]) for k in range(3)])
        bm = _map_until(s, lambda m: len(_confirmed(m)) == 3)
    boxes = _confirmed(bm)
    assert set(before) < set(boxes)
    (new,) = set(boxes) - set(before)
    assert int(new[1:]) > max(int(i[1:]) for i in before)
    assert all(boxes[i].n_observations == before[i].n_observations + 3 for i in before)


def test_unreadable_state_is_a_clear_error(procs, router, tmp_path):
    state = tmp_path / "state"
    state.mkdir()
    (state / "map.json").write_text('{"schema": "boxpush.coordinator.state", "version": 1}')
    p = procs.boxpush("bad", "coordinator", "--connect", router, "--state-dir", str(state))
    assert p.wait(20) == 2
    assert "map.json: tracks: missing" in procs.log("bad")


def test_ids_wait_for_a_save_that_succeeds(procs, router, tmp_path):
    """A box id is published only once it is saved: a restart can never issue it again."""
    import shutil

    state = tmp_path / "state"
    p = _start(procs, router, state, "coord1")
    blocker = state / "map.json"  # a directory where the file goes: every save fails
    blocker.mkdir()
    (blocker / "keep").write_text("")
    with open_session(make_config(connect=[router], env={})) as s:
        _publish(s, "r1", [(0.5 * k, ["A", "B"]) for k in range(1, 5)])
        _wait_log(procs, "coord1", "cannot save the map")
        time.sleep(1.0)
        ok, _ = _get(s, keys.map_(FLEET))
        assert ok and ok[0][1].boxes == (), ok
        ok, _ = _get(s, keys.all_map_boxes(FLEET))
        assert ok == []
        shutil.rmtree(blocker)  # the disk is back: the held ids follow the next save
        before = _confirmed(_map_until(s, lambda m: len(_confirmed(m)) == 2, timeout=5.0))
    assert (state / "map.json").is_file()
    os.kill(p.pid, signal.SIGKILL)
    p.wait(10)

    _start(procs, router, state, "coord2")
    with open_session(make_config(connect=[router], env={})) as s:
        after = _confirmed(_map_until(s, lambda m: len(_confirmed(m)) == 2))
    assert set(after) == set(before)
