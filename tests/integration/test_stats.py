"""The stats key: a real coordinator answers `get stats/coordinator/<id>` with its rejected
payloads by schema and its queue depths, and the counts follow what was sent to it."""

from __future__ import annotations

import time

import pytest

from protocol import keys
from protocol.session import make_config, open_session, query_stats

pytestmark = pytest.mark.integration


def _wait_for(session, expr, pred, timeout_s=20.0):
    deadline = time.monotonic() + timeout_s
    docs = {}
    while time.monotonic() < deadline:
        docs = query_stats(session, expr, timeout_s=1.0)
        if pred(docs):
            return docs
        time.sleep(0.1)
    raise AssertionError(f"stats never matched: {docs}")


def test_coordinator_counts_bad_payloads_by_schema_in_its_stats(procs, router):
    procs.boxpush("coordinator", "coordinator", "--connect", router)
    key = keys.stats("default", "coordinator", "coordinator")
    with open_session(make_config(connect=[router], env={})) as s:
        first = _wait_for(s, keys.all_stats("default"), lambda d: key in d)[key]
        assert first["rejected"] == {}
        assert set(first["queues"]) == {"input", "order"}
        # Declared publishers, each used once it matches the coordinator's subscriber: a put
        # from a session that does not know of the subscriber yet goes nowhere.
        pubs = {k: s.declare_publisher(k) for k in (
            keys.boxes("default", "r1"), keys.clock("default"),
            keys.robot("default", "r1", "status"))}
        deadline = time.monotonic() + 10
        while not all(p.matching_status.matching for p in pubs.values()):
            assert time.monotonic() < deadline, "the coordinator's subscribers never matched"
            time.sleep(0.05)
        for _ in range(3):
            pubs[keys.boxes("default", "r1")].put(b"\xc1 not msgpack")
        pubs[keys.clock("default")].put(b"")
        pubs[keys.robot("default", "r1", "status")].put(b"junk")  # the coordinator ignores it
        # Separate subscribers run their callbacks on their own threads: wait for all four.
        docs = _wait_for(s, key, lambda d: sum(d.get(key, {}).get("rejected", {}).values())
                         >= 4, timeout_s=10)
        assert docs[key]["rejected"] == {"boxpush.BoxObservations": 3, "boxpush.Clock": 1}
    assert "coordinator ready" in procs.log("coordinator")
