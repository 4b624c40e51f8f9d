"""Sensor sampling: rates, stamps, message contents, and determinism under a fixed seed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol import codec
from world_sim import scenario
from world_sim.sampler import Sampler
from world_sim.world import World


def drive(sc, seconds: float, want_camera=lambda rid: True, script=None):
    """Run a world and a sampler; return every encoded payload by (robot, topic)."""
    w = World(sc)
    s = Sampler(w)
    out: dict[tuple[str, str], list[bytes]] = {}
    msgs: dict[tuple[str, str], list] = {}
    for i in range(round(seconds / w.step_s)):
        if script:
            script(w, i)
        w.step()
        got = s.sample(want_camera)
        for topic, lst in (("encoders", got.encoders), ("scan", got.scans),
                           ("camera", got.frames)):
            for msg in lst:
                out.setdefault((msg.robot_id, topic), []).append(codec.encode(msg))
                msgs.setdefault((msg.robot_id, topic), []).append(msg)
        if got.truth is not None:
            msgs.setdefault(("", "truth"), []).append(got.truth)
    return out, msgs


def zigzag(w: World, i: int) -> None:
    if i % 10 == 0:
        turn = 0.1 if (i // 50) % 2 else -0.1
        for rid in w.robots:
            w.command(rid, 0.3 - turn, 0.3 + turn)


@pytest.fixture(scope="module")
def default_run():
    return drive(scenario.load(scenario.DEFAULT_SCENARIO), 2.0, script=zigzag)


def test_rates_stamps_and_sequence_numbers(default_run):
    _, msgs = default_run
    for rid in ("r1", "r2", "r3"):
        enc, scans, frames = (msgs[(rid, t)] for t in ("encoders", "scan", "camera"))
        assert len(enc) == 100 and len(scans) == 20 and len(frames) == 20
        assert [m.seq for m in scans] == list(range(20))
        dt = np.diff([m.stamp for m in scans])
        assert np.allclose(dt, 0.1, atol=1e-9)
        assert np.allclose(np.diff([m.stamp for m in enc]), 0.02, atol=1e-9)
    # robots' lasers are staggered over the period
    firsts = sorted(msgs[(rid, "scan")][0].stamp for rid in ("r1", "r2", "r3"))
    assert len(set(round(f, 6) for f in firsts)) == 3
    assert len(msgs[("", "truth")]) == 100  # 50 Hz


def test_messages_carry_geometry_mounts_and_intrinsics(default_run):
    _, msgs = default_run
    scan = msgs[("r1", "scan")][-1]
    assert scan.frame_id == "r1/laser" and scan.mount.x == 0.1 and len(scan.ranges) == 361
    frame = msgs[("r1", "camera")][-1]
    assert frame.image.shape == (240, 320, 3) and frame.frame_id == "r1/camera"
    assert frame.fx == pytest.approx(160 / math.tan(math.radians(30))) and frame.cx == 159.5
    assert frame.mount_height_m == 0.35
    enc = msgs[("r1", "encoders")][-1]
    assert enc.ticks_per_rev == 1024 and enc.wheel_radius_m == 0.05
    truth = msgs[("", "truth")][-1]
    assert [b.box_id for b in truth.boxes] == ["b1", "b2", "b3", "b4"]
    assert [r.robot_id for r in truth.robots] == ["r1", "r2", "r3"]


def test_ticks_count_the_distance_rolled():
    sc = scenario.loads('[[robots]]\nid = "r1"\npose = [1.0, 3.0, 0.0]\n'
                        '[robots.encoders]\nslip_var_m2_per_m = 0.0\n')

    def straight(w, i):
        if i % 10 == 0:
            w.command("r1", 0.25, 0.25)

    _, msgs = drive(sc, 4.0, script=straight)
    enc = msgs[("r1", "encoders")][-1]
    x = msgs[("", "truth")][-1].robots[0].pose.x - 1.0
    per_m = 1024 / (2 * math.pi * 0.05)
    assert enc.left_ticks == pytest.approx(x * per_m, abs=2 + 0.25 * 0.1 * per_m)
    assert enc.left_ticks == enc.right_ticks


def test_same_seed_and_commands_give_identical_sensor_data(default_run):
    again, _ = drive(scenario.load(scenario.DEFAULT_SCENARIO), 2.0, script=zigzag)
    first, _ = default_run
    assert again.keys() == first.keys()
    for k in first:
        assert again[k] == first[k], k


def test_another_seed_gives_other_noise():
    sc = scenario.load(scenario.DEFAULT_SCENARIO)
    a, _ = drive(sc, 0.5)
    b, _ = drive(scenario.parse({**_doc(), "seed": 99}), 0.5)
    assert a[("r1", "scan")] != b[("r1", "scan")]


def _doc():
    import tomllib
    return tomllib.loads(scenario.DEFAULT_SCENARIO.read_text())


def test_a_frame_does_not_depend_on_earlier_frames_being_rendered(default_run):
    _, every = default_run
    _, some = drive(scenario.load(scenario.DEFAULT_SCENARIO), 2.0,
                    want_camera=lambda rid: rid != "r2", script=zigzag)
    assert ("r2", "camera") not in some
    assert [m.seq for m in some[("r1", "camera")]] == list(range(20))
    for x, y in zip(every[("r1", "camera")], some[("r1", "camera")]):
        assert x == y
    assert every[("r2", "scan")] and all(
        x == y for x, y in zip(every[("r2", "scan")], some[("r2", "scan")]))


def test_fast_rates_32_hz_laser_and_30_hz_camera_keep_their_mean_rate():
    sc = scenario.loads('[[robots]]\nid = "r1"\npose = [1.0, 1.0, 0.0]\n'
                        '[robots.laser]\nrate_hz = 32.0\n[robots.camera]\nrate_hz = 30.0\n')
    _, msgs = drive(sc, 2.0)
    scans, frames = msgs[("r1", "scan")], msgs[("r1", "camera")]
    assert len(scans) == 64 and len(frames) == 60
    gaps = np.diff([m.stamp for m in scans])
    assert gaps.min() >= 0.03 - 1e-9 and gaps.max() <= 0.04 + 1e-9  # within one 10 ms step
