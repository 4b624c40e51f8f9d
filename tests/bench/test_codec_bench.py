"""`boxpush bench codec`: one row per message type, instances that survive the codec, and the
JSON document a reader relies on. No timing thresholds: the figures depend on the machine."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from bench import codec as bench
from protocol import messages as m
from protocol.codec import decode, encode
from support import REPO, child_env

TIME_KEYS = ("encode_median_us", "encode_p90_us", "decode_median_us", "decode_p90_us",
             "baseline_pack_median_us", "baseline_pack_p90_us", "baseline_unpack_median_us",
             "baseline_unpack_p90_us")


def check_rows(rows: list[dict]) -> None:
    assert [r["type"] for r in rows] == [t.__name__ for t in m.MESSAGE_TYPES]
    assert [r["schema"] for r in rows] == [t.SCHEMA for t in m.MESSAGE_TYPES]
    for r in rows:
        assert r["bytes"] > 0 and r["instance"], r
        for k in TIME_KEYS:
            assert r[k] > 0, (r["type"], k)
        assert r["encode_p90_us"] >= r["encode_median_us"]
        assert r["decode_p90_us"] >= r["decode_median_us"]
        ours = r["encode_median_us"] + r["decode_median_us"]
        base = r["baseline_pack_median_us"] + r["baseline_unpack_median_us"]
        assert r["msgs_per_s"] == pytest.approx(1e6 / ours)
        assert r["ratio"] == pytest.approx(ours / base)


def test_measure_has_one_row_per_message_type():
    res = bench.measure(repeat=10)
    check_rows(res["rows"])
    assert res["repeat"] == 10 and res["cpu_count"] >= 1 and len(res["loadavg"]) == 3
    by_type = {r["type"]: r for r in res["rows"]}
    insts = bench.instances()
    for cls, (_, msg) in insts.items():
        assert by_type[cls.__name__]["bytes"] == len(encode(msg))
    assert by_type["CameraFrame"]["bytes"] > 320 * 240 * 3
    assert by_type["Scan"]["bytes"] > 361 * 4
    text = bench.table(res)
    assert all(t.__name__ in text for t in m.MESSAGE_TYPES)
    assert max(len(line) for line in text.splitlines()) <= 100


@pytest.mark.parametrize("cls", m.MESSAGE_TYPES, ids=lambda t: t.__name__)
def test_instance_round_trips(cls):
    what, msg = bench.instances()[cls]
    assert type(msg) is cls and what
    payload = encode(msg)
    back = decode(payload, cls)
    assert back == msg
    assert back.SCHEMA == msg.SCHEMA == cls.SCHEMA
    assert (back.stamp, back.seq, back.source) == (msg.stamp, msg.seq, msg.source)
    # The baseline packs the same wire map the codec does.
    assert bench._pack(bench.wire(msg)) == payload
    assert bench._unpack(payload)["schema"] == cls.SCHEMA


def test_instances_are_the_sizes_the_benchmark_names():
    insts = bench.instances()
    scan = insts[m.Scan][1]
    assert scan.ranges.shape == (361,) and scan.ranges.dtype == np.float32
    assert float(scan.ranges.min()) < scan.range_max_m  # the scan sees something
    frame = insts[m.CameraFrame][1]
    assert frame.image.shape == (240, 320, 3) and frame.image.std() > 0
    truth = insts[m.Truth][1]
    assert len(truth.robots) == 3 and len(truth.boxes) == 4
    assert len(insts[m.BoxObservations][1].observations) == 1
    boxmap = insts[m.BoxMap][1]
    assert len(boxmap.boxes) == 10 and len({b.box_id for b in boxmap.boxes}) == 10
    back = decode(encode(boxmap), m.BoxMap)
    assert [b.box_id for b in back.boxes] == [b.box_id for b in boxmap.boxes]
    np.testing.assert_array_equal(back.boxes[3].pose.covariance, boxmap.boxes[3].pose.covariance)


def test_cli_json_document():
    out = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "bench", "codec", "--json", "--repeat", "20"],
        cwd=REPO, env=child_env(), capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res["repeat"] == 20
    check_rows(res["rows"])


def test_cli_refuses_too_few_repeats():
    out = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "bench", "codec", "--repeat", "3"],
        cwd=REPO, env=child_env(), capture_output=True, text=True, timeout=60)
    assert out.returncode != 0 and "--repeat" in out.stderr
