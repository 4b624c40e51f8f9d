"""`boxpush bench fuzz`: the generator's payloads are all refused and cover every mutation, and
a short run against the real fleet counts every payload on every subscribed key, with nothing
crashed, the fleet still working, and every process ended by pid after."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from bench import fuzz as fuzz_bench
from bench import mutate
from bench.latency import pid_running
from protocol import codec
from protocol import messages as m
from protocol import subscriptions as subs
from support import REPO, child_env


@pytest.mark.parametrize("cls", m.MESSAGE_TYPES, ids=lambda c: c.__name__)
def test_valid_messages_decode_and_every_payload_is_refused(cls):
    rng = np.random.default_rng(7)
    for _ in range(10):
        msg = mutate.valid_message(cls, rng)
        assert codec.decode(codec.encode(msg), cls) == msg
    tally = mutate.Tally()
    got = list(mutate.payloads(cls, 120, rng, tally))
    assert len(got) == 120 and sum(tally.yielded.values()) == 120
    for _name, p in got:
        with pytest.raises(codec.DecodeError):
            codec.decode(p, cls)
    assert set(tally.yielded) == set(mutate.MUTATIONS), "a mutation never made a bad payload"
    assert tally.escaped == {}


def test_the_generator_repeats_from_its_seed():
    a = list(mutate.payloads(m.Scan, 50, np.random.default_rng(3)))
    b = list(mutate.payloads(m.Scan, 50, np.random.default_rng(3)))
    assert a == b and len({p for _, p in a}) == 50


def test_targets_cover_every_kind_some_process_decodes():
    t = fuzz_bench.targets("f", ["r1", "r2"], view=True)
    decoded = {k for subs_ in subs.SUBSCRIPTIONS.values() for s in subs_ for k, _ in s.kinds}
    assert set(t) == decoded
    assert {r.name for r in t["map_box"]["receivers"]} == {"robot-r1", "robot-r2", "view"}
    assert t["tick"]["key"] == "boxpush/f/world/robots/r1/tick"


@pytest.mark.integration
def test_a_short_fuzz_counts_every_payload_and_the_fleet_survives():
    out = subprocess.run([sys.executable, "-m", "fleet.cli", "bench", "fuzz", "--per-key", "300",
                          "--warmup", "2", "--after", "5", "--json"],
                         cwd=REPO, env=child_env(), capture_output=True, text=True, timeout=280)
    doc = json.loads(out.stdout) if out.stdout.strip().startswith("{") else None
    assert doc is not None, out.stderr[-3000:]
    assert doc["ok"], json.dumps({k: doc[k] for k in ("crashed", "handler_errors", "escapes",
                                                      "after", "all_counted")}, indent=1)
    assert out.returncode == 0
    assert set(doc["keys"]) == set(fuzz_bench.targets("fuzz", ["r1", "r2", "r3"], True))
    for kind, k in doc["keys"].items():
        assert k["sent"] == 300, kind
        for name, r in k["receivers"].items():
            if r["latest_only"]:
                assert 1 <= r["counted"] <= 300, (kind, name, r)
            else:
                assert r["counted"] == 300, (kind, name, r)
    assert all(v > 0 for v in doc["after"]["poses_per_robot"].values())
    for c in doc["children"]:
        assert c["returncode"] is not None and not pid_running(c["pid"], c["started"]), c
