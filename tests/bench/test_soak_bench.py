"""`boxpush bench soak`: the fits and counters on known data, and a one-minute run of the real
fleet that produces the report, with nothing crashed and every process ended by pid after."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from bench import soak
from bench.latency import pid_running
from support import REPO, child_env


def test_fit_slope_recovers_a_line_and_its_error_grows_with_noise():
    t = [i / 10 for i in range(20)]
    slope, se = soak.fit_slope(t, [3.0 + 2.0 * x for x in t])
    assert slope == pytest.approx(2.0) and se == pytest.approx(0.0, abs=1e-12)
    noisy = [3.0 + 2.0 * x + (0.5 if i % 2 else -0.5) for i, x in enumerate(t)]
    slope, se = soak.fit_slope(t, noisy)
    assert slope == pytest.approx(2.0, abs=0.3) and se > 0.05
    assert all(math.isnan(v) for v in soak.fit_slope([1.0, 2.0], [1.0, 2.0]))


def test_verdict_flat_growing_unclear():
    thr = soak.threshold_mb_h(240.0)
    assert thr == pytest.approx(1.0)  # 10 % of 240 MB in 24 h
    assert soak.verdict(0.5, 5.0, thr) == "flat"
    assert soak.verdict(-3.0, 0.1, thr) == "flat"
    assert soak.verdict(5.0, 1.0, thr) == "growing"
    assert soak.verdict(2.0, 1.0, thr) == "unclear"


def test_seq_counter_counts_gaps_steps_back_and_bad_headers_per_kind():
    c = soak.SeqCounter()
    for s in (0, 1, 2, 5, 6):  # 3 and 4 lost
        c.add("boxpush/f/robots/r1/pose", s)
    for s in (0, 1, 1, 0):  # a repeat, then a restart from 0
        c.add("boxpush/f/robots/r2/pose", s)
    c.add("boxpush/f/map", 7)
    c.add("boxpush/f/map", None)
    k = c.by_kind()
    assert k["pose"] == {"keys": 2, "messages": 9, "seq_gaps": 2, "steps_back": 2,
                         "bad_headers": 0}
    assert k["map"] == {"keys": 1, "messages": 1, "seq_gaps": 0, "steps_back": 0,
                        "bad_headers": 1}


def test_summarise_fits_after_the_warmup_only():
    samples = [{"t": t, "rss": {"p": (50.0 if t < 100 else 100.0 + t / 3600.0)},
                "queues": {"p": {"q": 3}}} for t in range(0, 1000, 10)]
    d = soak.summarise(samples, warmup_s=100.0)["p"]
    assert d["rss_mb_start"] == 50.0 and d["slope_mb_h"] == pytest.approx(1.0, abs=1e-6)
    assert d["verdict"] == "growing"  # 1 MB/h against 10 % of 50 MB a day: 0.21 MB/h
    assert d["slope_late_mb_h"] == pytest.approx(1.0, abs=1e-6) and d["verdict_late"] == "growing"
    assert d["queues"]["q"] == {"start": 3, "end": 3, "max": 3, "mean": 3.0,
                                "slope_per_h": 0.0, "slope_se_per_h": 0.0}


def test_a_step_then_flat_is_growing_overall_but_flat_late():
    samples = [{"t": t, "rss": {"p": 100.0 if t < 300 else 120.0}, "queues": {}}
               for t in range(0, 1800, 10)]
    d = soak.summarise(samples, warmup_s=120.0)["p"]
    assert d["verdict"] == "growing" and d["verdict_late"] == "flat"


def test_the_anonymous_part_gets_its_own_fits():
    """File-backed pages of code paged in grow VmRSS; RssAnon, fitted apart, stays flat."""
    samples = [{"t": t, "rss": {"p": 100.0 + t / 3600.0}, "rss_anon": {"p": 40.0},
                "queues": {}} for t in range(0, 1800, 10)]
    d = soak.summarise(samples, warmup_s=120.0)["p"]
    assert d["slope_mb_h"] == pytest.approx(1.0, abs=1e-6)
    assert d["anon_slope_mb_h"] == pytest.approx(0.0, abs=1e-9)
    assert d["anon_slope_late_mb_h"] == pytest.approx(0.0, abs=1e-9)
    assert d["anon_mb_end"] == 40.0
    old = soak.summarise([{k: v for k, v in s.items() if k != "rss_anon"} for s in samples],
                         warmup_s=120.0)["p"]
    assert "anon_slope_mb_h" not in old  # samples saved before RssAnon was read


@pytest.mark.integration
def test_a_one_minute_soak_reports_every_process_and_key_and_ends_them():
    out = subprocess.run([sys.executable, "-m", "fleet.cli", "bench", "soak", "--minutes", "1",
                          "--sample-every", "5", "--warmup", "10", "--json"],
                         cwd=REPO, env=child_env(), capture_output=True, text=True, timeout=280)
    assert out.returncode == 0, out.stderr[-3000:]
    doc = json.loads(out.stdout)
    assert doc["ok"] and doc["crashed"] == [] and doc["silent_at_end"] == []
    names = {"router", "world", "coordinator", "view", "robot-r1", "robot-r2", "robot-r3"}
    assert set(doc["processes"]) == names
    for name, p in doc["processes"].items():
        assert p["samples"] >= 8 and p["rss_mb_start"] > 10, (name, p)
        assert p["verdict"] in ("flat", "growing", "unclear")
    assert set(doc["processes"]["coordinator"]["queues"]) == {"input", "order"}
    assert set(doc["processes"]["robot-r1"]["queues"]) == {"worker"}
    for kind in ("tick", "scan", "encoders", "cmd", "ack", "pose", "clock"):
        assert doc["keys"][kind]["messages"] > 0, kind
    assert doc["factor"] > 0
    for c in doc["children"]:
        assert c["returncode"] is not None and not pid_running(c["pid"], c["started"]), c
