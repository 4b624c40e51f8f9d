"""The persisted map: exact round trip, checked loading, one owner per directory, and atomic
writes that a SIGKILL at any moment cannot tear."""

from __future__ import annotations

import json
import os
import signal
import sys
import time

import numpy as np
import pytest

from coordinator.fusion import Estimate
from coordinator.store import FILE_NAME, State, StateError, StateStore, write_atomic
from coordinator.tracks import BoxSize, Track
from support import REPO


def _track(serial: int, rng) -> Track:
    A = rng.normal(size=(3, 3)) * 0.01
    est = Estimate(rng.uniform(-5, 5, 3), A @ A.T + np.eye(3) * 1e-6,
                   {"r1": np.diag(rng.uniform(1e-4, 1e-2, 3)), "r2": np.eye(3) * 1e-5})
    return Track(f"m{serial}", est, "confirmed", 1.5, 2.25 + serial, ("r1", "r2"), 4 + serial,
                 ("red", "blue"), True, 3, 1,
                 BoxSize("0_8x0_6", 0.8, 0.6) if serial % 2 else BoxSize())


def test_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(3)
    state = State(tuple(_track(i, rng) for i in (1, 4, 9)), 12, 33.5, ("r3",))
    store = StateStore(tmp_path).lock()
    assert store.load() is None
    store.save(state)
    got = store.load()
    assert got.next_serial == 12 and got.now_s == 33.5 and got.robots_gone == ("r3",)
    for a, b in zip(state.tracks, got.tracks):
        assert a.track_id == b.track_id and a.state == b.state and a.robots == b.robots
        assert a.n_obs == b.n_obs and a.faces == b.faces and a.stamp_s == b.stamp_s
        assert (a.heading_known, a.face_agree, a.face_conflict, a.size) == (
            b.heading_known, b.face_agree, b.face_conflict, b.size)
        np.testing.assert_array_equal(a.mean, b.mean)
        np.testing.assert_array_equal(a.estimate.indep, b.estimate.indep)
        assert set(a.estimate.shared) == set(b.estimate.shared)
        for k in a.estimate.shared:
            np.testing.assert_array_equal(a.estimate.shared[k], b.estimate.shared[k])
    store.unlock()


def test_next_serial_never_below_a_stored_id(tmp_path):
    rng = np.random.default_rng(4)
    store = StateStore(tmp_path).lock()
    store.save(State((_track(41, rng),), next_serial=3))
    assert store.load().next_serial == 42


@pytest.mark.parametrize("edit, field", [
    (lambda d: d["tracks"][1].update(mean=[1.0, "x", 0.0]), r"tracks\[1\]\.mean\[1\]"),
    (lambda d: d["tracks"][0]["indep"].__setitem__(0, [1.0, 2.0, 3.0]), r"tracks\[0\]\.indep"),
    (lambda d: d["tracks"][0].pop("state"), r"tracks\[0\]\.state: missing"),
    (lambda d: d["tracks"][0].update(track_id="b/1"), r"tracks\[0\]\.track_id"),
    (lambda d: d["tracks"][1].update(track_id="m1"), r"duplicate track ids"),
    (lambda d: d.update(version=99), r"version"),
    (lambda d: d.update(next_serial=-1), r"next_serial"),
])
def test_a_bad_file_is_an_error_naming_the_field(tmp_path, edit, field):
    rng = np.random.default_rng(5)
    store = StateStore(tmp_path).lock()
    store.save(State((_track(1, rng), _track(2, rng)), 3))
    d = json.loads(store.path.read_text())
    edit(d)
    store.path.write_text(json.dumps(d))
    with pytest.raises(StateError, match=field) as e:
        store.load()
    assert FILE_NAME in str(e.value)


def test_truncated_file_is_an_error_not_an_empty_map(tmp_path):
    store = StateStore(tmp_path).lock()
    store.save(State((_track(1, np.random.default_rng(6)),), 2))
    raw = store.path.read_bytes()
    store.path.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(StateError, match="not JSON"):
        store.load()


def test_one_coordinator_per_directory_and_leftovers_cleaned(tmp_path):
    (tmp_path / f".{FILE_NAME}.12345.tmp").write_text("{half a write")
    a = StateStore(tmp_path).lock()
    assert not list(tmp_path.glob("*.tmp"))
    with pytest.raises(StateError, match="in use"):
        StateStore(tmp_path).lock()
    a.unlock()
    StateStore(tmp_path).lock().unlock()


def test_write_atomic_replaces_whole(tmp_path):
    p = tmp_path / "f"
    write_atomic(p, b"one")
    write_atomic(p, b"two" * 1000)
    assert p.read_bytes() == b"two" * 1000 and not list(tmp_path.glob(".f.*"))


WRITER = r"""
import sys, numpy as np
sys.path.insert(0, sys.argv[2])
from coordinator.fusion import Estimate
from coordinator.store import State, StateStore
from coordinator.tracks import BoxSize, Track
store = StateStore(sys.argv[1]).lock()
rng = np.random.default_rng(0)
tracks = []
for k in range(1, 100000):
    est = Estimate(rng.uniform(-5, 5, 3), np.eye(3) * 1e-3,
                   {f"r{j}": np.eye(3) * 1e-4 for j in range(8)})
    tracks.append(Track(f"m{k}", est, "confirmed", 0.0, float(k), ("r1",), k))
    store.save(State(tuple(tracks[-400:]), k + 1, float(k)))
    if k == 1:
        print("writing", flush=True)
"""


def test_sigkill_during_writes_leaves_a_readable_map(procs, tmp_path):
    rng = np.random.default_rng(11)
    state_dir = tmp_path / "state"
    last = 0
    for round_ in range(6):
        p = procs.start(f"writer{round_}", [sys.executable, "-c", WRITER, str(state_dir), str(REPO)])
        deadline = time.monotonic() + 20
        while "writing" not in procs.log(f"writer{round_}") and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(rng.uniform(0.05, 0.4))
        os.kill(p.pid, signal.SIGKILL)
        p.wait(10)
        state = StateStore(state_dir).lock()
        s = state.load()
        state.unlock()
        # A whole file: its last track is b<next_serial - 1>, its clock that serial.
        assert s is not None and s.tracks[-1].track_id == f"m{s.next_serial - 1}"
        assert s.now_s == s.next_serial - 1 and len(s.tracks) == min(400, s.next_serial - 1)
        last = max(last, s.next_serial)
    assert last > 2
