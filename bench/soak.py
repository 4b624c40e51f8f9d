"""``boxpush bench soak``: the fleet flat out for N wall minutes; memory, queues and lost messages.

Real processes (bench/live.py: router, world, coordinator, one process per robot and, unless
``--no-view``, ``boxpush view``) run ``--scenario`` at realtime factor 0 for ``--minutes`` wall
minutes (default 30). Every ``--sample-every`` wall seconds (default 10) this bench reads:

* each process's resident memory, ``VmRSS`` in /proc/<pid>/status (by the pid it started),
  and its anonymous part ``RssAnon`` (the heap, allocator arenas, Python's and the Zenoh
  runtime's memory); the rest is mostly ``RssFile``, pages of the shared libraries and modules
  mapped from files, which grows as code first run is paged in and which the kernel may drop;
* each process's queue depths from its stats key (docs/protocol.md, Statistics): the world's
  pending wheel commands, each robot's worker queue, the coordinator's input queue and its
  batches waiting for acks, the view's page outboxes;
* the sim time (the world's stats).

Meanwhile one subscriber on ``boxpush/<fleet>/**`` reads every payload's header
(recording/header.py) and counts, per key, messages, **seq gaps** (a seq more than one past the
previous one on that key: the messages between were lost) and **steps back** (a seq at or below
the previous one: a repeat, a reorder, or a publisher that started again from 0, like a map
box's publisher after the box was removed and made again). Counts are summed per key kind.

Per process the report gives RSS at start and end and the least-squares slope of RSS over wall
time in MB/hour with its standard error, fitted to the samples after ``--warmup`` wall seconds
(default 120 s: imports, first maps and caches are not leaks). The threshold: a slope is
**flat** if at that rate the process would grow by less than 10 % of its start RSS in 24 h
(``0.1 * rss_start / 24`` MB/h, e.g. 0.42 MB/h for 100 MB): a fleet left running for a day must
not need a restart for memory. **growing** if the slope minus two standard errors is above the
threshold, **unclear** otherwise (a short run cannot tell). The same fit over the second half of
those samples (``slope_late``) tells a leak, whose slope stays, from the tail of the start-up
and a one-off allocation (a step), whose slope falls to nothing. ``RssAnon`` gets the same two
fits (``anon_slope_mb_h``, ``anon_slope_late_mb_h``): a leak of memory is anonymous. Queue
depths get the whole fit, in items per hour, with their maximum.

At the end every process must still be running and answering its stats key; ``ok`` says so.
A short run (``--minutes 1``) is the test suite's smoke (tests/bench/test_soak_bench.py).
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import math
import os
import platform
import sys
import threading
import time
from collections import defaultdict

from protocol import keys

from .latency import BenchError, sigterm_as_interrupt

DAY_GROWTH = 0.10  # flat: less than 10 % of the start RSS in 24 h at the fitted rate


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from world_sim.scenario import DEFAULT_SCENARIO

    parser.add_argument("--minutes", type=float, default=30.0,
                        help="wall minutes to run (default 30)")
    parser.add_argument("--sample-every", type=float, default=10.0, metavar="S",
                        help="wall seconds between samples (default 10)")
    parser.add_argument("--warmup", type=float, default=120.0, metavar="S",
                        help="wall seconds left out of the fits (default 120; at most a quarter "
                             "of the run)")
    parser.add_argument("--scenario", default=str(DEFAULT_SCENARIO), help="scenario TOML")
    parser.add_argument("--no-view", action="store_true", help="do not run boxpush view")
    parser.add_argument("--json", action="store_true", help="print a JSON document")


# --- pure parts ------------------------------------------------------------------------------


def fit_slope(t: list[float], y: list[float]) -> tuple[float, float]:
    """Least-squares slope of ``y`` over ``t`` and its standard error (nan if under 3 points
    or ``t`` constant)."""
    n = len(t)
    if n < 3:
        return math.nan, math.nan
    mt, my = sum(t) / n, sum(y) / n
    sxx = sum((a - mt) ** 2 for a in t)
    if sxx <= 0:
        return math.nan, math.nan
    b = sum((a - mt) * (v - my) for a, v in zip(t, y)) / sxx
    a0 = my - b * mt
    ssr = sum((v - a0 - b * a) ** 2 for a, v in zip(t, y))
    return b, math.sqrt(ssr / (n - 2) / sxx)


def threshold_mb_h(rss_start_mb: float) -> float:
    return DAY_GROWTH * rss_start_mb / 24.0


def verdict(slope: float, se: float, threshold: float) -> str:
    if math.isnan(slope):
        return "unclear"
    if slope <= threshold:
        return "flat"
    if slope - 2.0 * se > threshold:
        return "growing"
    return "unclear"


class SeqCounter:
    """Per key: messages, seq gaps (messages lost between two seqs), steps back, bad headers.
    ``add`` from one thread (one subscriber's callback), ``by_kind`` from any."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.last: dict[str, int] = {}
        self.counts: dict[str, list[int]] = defaultdict(lambda: [0, 0, 0, 0])

    def add(self, key: str, seq: int | None) -> None:
        with self._lock:
            c = self.counts[key]
            if seq is None:
                c[3] += 1
                return
            c[0] += 1
            last = self.last.get(key)
            if last is not None:
                if seq > last + 1:
                    c[1] += seq - last - 1
                elif seq <= last:
                    c[2] += 1
            self.last[key] = seq

    def by_kind(self) -> dict[str, dict[str, int]]:
        out: dict[str, dict[str, int]] = {}
        with self._lock:
            items = [(k, list(v)) for k, v in self.counts.items()]
        for key, (n, gaps, back, bad) in items:
            try:
                kind = keys.parse(key).kind
            except keys.KeyError_:
                kind = "other"
            d = out.setdefault(kind, {"keys": 0, "messages": 0, "seq_gaps": 0, "steps_back": 0,
                                      "bad_headers": 0})
            d["keys"] += 1
            d["messages"] += n
            d["seq_gaps"] += gaps
            d["steps_back"] += back
            d["bad_headers"] += bad
        return dict(sorted(out.items()))


def rss_mb(pid: int) -> float | None:
    """VmRSS of ``pid`` in MB (10^6 bytes), from /proc/<pid>/status; None if it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024 / 1e6
    except (OSError, ValueError, IndexError):
        return None
    return None


def rss_anon_mb(pid: int) -> float | None:
    """RssAnon of ``pid`` in MB (10^6 bytes), from /proc/<pid>/status; None if it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("RssAnon:"):
                    return int(line.split()[1]) * 1024 / 1e6
    except (OSError, ValueError, IndexError):
        return None
    return None


def summarise(samples: list[dict], warmup_s: float) -> dict:
    """Per process: RSS start/end/max, the fitted slope, its error and verdict; per queue the
    same fit. ``samples``: ``{"t": wall s, "rss": {name: MB}, "queues": {name: {q: depth}}}``."""
    fit = [s for s in samples if s["t"] >= warmup_s] or samples
    names = sorted({n for s in samples for n in s["rss"]})
    out = {}
    for name in names:
        have = [(s["t"], s["rss"][name]) for s in samples if s["rss"].get(name) is not None]
        if not have:
            continue
        pts = [(s["t"] / 3600.0, s["rss"][name]) for s in fit if s["rss"].get(name) is not None]
        slope, se = fit_slope([p[0] for p in pts], [p[1] for p in pts])
        late = pts[len(pts) // 2:]
        slope2, se2 = fit_slope([p[0] for p in late], [p[1] for p in late])
        start = have[0][1]
        thr = threshold_mb_h(start)
        d = {"rss_mb_start": round(start, 2), "rss_mb_end": round(have[-1][1], 2),
             "rss_mb_max": round(max(v for _, v in have), 2),
             "rss_mb_at_warmup": round(pts[0][1], 2) if pts else None,
             "slope_mb_h": _r(slope), "slope_se_mb_h": _r(se), "threshold_mb_h": round(thr, 3),
             "verdict": verdict(slope, se, thr),
             "slope_late_mb_h": _r(slope2), "slope_late_se_mb_h": _r(se2),
             "verdict_late": verdict(slope2, se2, thr), "samples": len(have), "queues": {}}
        anon = [(s["t"] / 3600.0, s["rss_anon"][name]) for s in fit
                if s.get("rss_anon", {}).get(name) is not None]
        if anon:
            a1, ase1 = fit_slope([p[0] for p in anon], [p[1] for p in anon])
            late_a = anon[len(anon) // 2:]
            a2, ase2 = fit_slope([p[0] for p in late_a], [p[1] for p in late_a])
            d.update({"anon_mb_at_warmup": round(anon[0][1], 2),
                      "anon_mb_end": round(anon[-1][1], 2), "anon_slope_mb_h": _r(a1),
                      "anon_slope_se_mb_h": _r(ase1), "anon_slope_late_mb_h": _r(a2),
                      "anon_slope_late_se_mb_h": _r(ase2)})
        qnames = sorted({q for s in samples for q in s["queues"].get(name, {})})
        for q in qnames:
            qpts = [(s["t"] / 3600.0, s["queues"][name][q]) for s in fit
                    if q in s["queues"].get(name, {})]
            allq = [s["queues"][name][q] for s in samples if q in s["queues"].get(name, {})]
            qs, qse = fit_slope([p[0] for p in qpts], [p[1] for p in qpts])
            d["queues"][q] = {"start": allq[0], "end": allq[-1], "max": max(allq),
                              "mean": round(sum(allq) / len(allq), 2),
                              "slope_per_h": _r(qs), "slope_se_per_h": _r(qse)}
        out[name] = d
    return out


def _r(v: float, nd: int = 3):
    return None if v is None or math.isnan(v) else round(v, nd)


# --- the run ---------------------------------------------------------------------------------


def soak(scenario: str, minutes: float, sample_every_s: float = 10.0, warmup_s: float = 120.0,
         view: bool = True, progress=None) -> dict:
    """Run the fleet for ``minutes`` wall minutes and return the report (module doc)."""
    from recording.header import BadHeader, read_header

    from .live import LiveFleet

    duration_s = minutes * 60.0
    warmup_s = min(warmup_s, duration_s / 4.0)
    seqs = SeqCounter()
    samples: list[dict] = []
    doc: dict = {"scenario": scenario, "minutes": minutes, "sample_every_s": sample_every_s,
                 "warmup_s": warmup_s, "realtime_factor": 0.0,
                 "machine": machine(), "loadavg_start": list(os.getloadavg())}
    with LiveFleet(scenario, realtime_factor=0.0, fleet="soak", view=view) as f:
        import zenoh

        put = zenoh.SampleKind.PUT

        def on_sample(sample) -> None:
            if sample.kind != put:
                return
            key = str(sample.key_expr)
            if "/stats/" in key:
                return
            try:
                seqs.add(key, read_header(sample.payload.to_bytes()).seq)
            except BadHeader:
                seqs.add(key, None)

        sub = f.session.declare_subscriber(keys.everything(f.fleet), on_sample)
        pids = f.pids()
        t0 = time.monotonic()
        sim0 = None
        crashed: list[dict] = []
        try:
            while True:
                now = time.monotonic() - t0
                stats = f.stats(timeout_s=2.0)
                sim = stats.get("world", {}).get("sim_time_s")
                if sim0 is None and sim is not None:
                    sim0 = (now, sim)
                samples.append({"t": now, "sim_time_s": sim,
                                "rss": {n: rss_mb(p) for n, p in pids.items()},
                                "rss_anon": {n: rss_anon_mb(p) for n, p in pids.items()},
                                "queues": {n: d.get("queues", {}) for n, d in stats.items()}})
                if progress is not None:
                    progress(samples[-1], seqs)
                crashed = f.dead()
                if crashed or now >= duration_s:
                    break
                time.sleep(max(0.0, min(sample_every_s, duration_s - now) -
                               (time.monotonic() - t0 - now)))
            final = f.stats(timeout_s=3.0)
            doc["answering_at_end"] = sorted(final)
            doc["silent_at_end"] = sorted(set(f.stats_keys()) - set(final))
            doc["rejected_at_end"] = {n: d.get("rejected", {}) for n, d in final.items()}
        finally:
            try:
                sub.undeclare()
            except Exception:
                pass
        doc["crashed"] = crashed
    doc["children"] = f.children.summary()  # after close: each ended, by pid
    end = samples[-1]
    doc["wall_s"] = round(end["t"], 1)
    if sim0 is not None and end["sim_time_s"] is not None and end["t"] > sim0[0]:
        doc["sim_time_s"] = [round(sim0[1], 2), round(end["sim_time_s"], 2)]
        doc["factor"] = round((end["sim_time_s"] - sim0[1]) / (end["t"] - sim0[0]), 3)
    doc["loadavg_end"] = list(os.getloadavg())
    doc["processes"] = summarise(samples, warmup_s)
    doc["keys"] = seqs.by_kind()
    doc["samples"] = samples
    doc["ok"] = not doc["crashed"] and not doc["silent_at_end"]
    return doc


def machine() -> dict:
    model = ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        zv = importlib.metadata.version("eclipse-zenoh")
    except importlib.metadata.PackageNotFoundError:
        zv = "?"
    return {"cpus": os.cpu_count(), "cpu": model, "kernel": platform.release(),
            "python": platform.python_version(), "zenoh": zv}


# --- output ----------------------------------------------------------------------------------


def _f(v, fmt="{:.2f}") -> str:
    return "-" if v is None else fmt.format(v)


def table(doc: dict) -> str:
    m = doc["machine"]
    lines = [f"soak: {doc['scenario']} at realtime factor 0 for {doc['wall_s'] / 60:.1f} wall "
             f"minutes (sim {_f(doc.get('sim_time_s', [None, None])[1], '{:.0f}')} s, factor "
             f"{_f(doc.get('factor'))}); samples every {doc['sample_every_s']:g} s, fits after "
             f"{doc['warmup_s']:g} s",
             f"machine: {m['cpus']} CPUs ({m['cpu']}), Linux {m['kernel']}, Python {m['python']}, "
             f"zenoh {m['zenoh']}; load average "
             f"{' '.join(f'{x:.2f}' for x in doc['loadavg_start'])} at the start, "
             f"{' '.join(f'{x:.2f}' for x in doc['loadavg_end'])} at the end",
             "",
             f"{'process':<14} {'RSS start':>9} {'end':>8} {'max':>8} {'slope MB/h':>11} "
             f"{'+-':>6} {'flat <':>7}  verdict   {'2nd half':>9} {'+-':>6}  verdict   "
             f"{'anon':>6} {'anon 2nd':>8}  queues (end/max, slope per h)"]
    for name, p in doc["processes"].items():
        qs = ", ".join(f"{q} {v['end']}/{v['max']} ({_f(v['slope_per_h'], '{:+.1f}')})"
                       for q, v in p["queues"].items()) or "-"
        lines.append(f"{name:<14} {p['rss_mb_start']:>9.1f} {p['rss_mb_end']:>8.1f} "
                     f"{p['rss_mb_max']:>8.1f} {_f(p['slope_mb_h'], '{:+.2f}'):>11} "
                     f"{_f(p['slope_se_mb_h']):>6} {p['threshold_mb_h']:>7.2f}  "
                     f"{p['verdict']:<9} {_f(p['slope_late_mb_h'], '{:+.2f}'):>9} "
                     f"{_f(p['slope_late_se_mb_h']):>6}  {p['verdict_late']:<9} "
                     f"{_f(p.get('anon_slope_mb_h'), '{:+.2f}'):>6} "
                     f"{_f(p.get('anon_slope_late_mb_h'), '{:+.2f}'):>8}  {qs}")
    lines += ["", f"{'key kind':<12} {'keys':>5} {'messages':>10} {'seq gaps':>9} "
                  f"{'steps back':>10} {'bad hdr':>8}"]
    for kind, k in doc["keys"].items():
        lines.append(f"{kind:<12} {k['keys']:>5} {k['messages']:>10} {k['seq_gaps']:>9} "
                     f"{k['steps_back']:>10} {k['bad_headers']:>8}")
    lines.append("")
    lines.append(f"crashed: {[c['name'] for c in doc['crashed']] or 'none'}; not answering at "
                 f"the end: {doc['silent_at_end'] or 'none'}; ok: {doc['ok']}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    sigterm_as_interrupt()
    if not args.minutes > 0 or not args.sample_every > 0:
        print("bench soak: --minutes and --sample-every must be > 0", file=sys.stderr)
        return 2

    def progress(s, seqs) -> None:
        rss = " ".join(f"{n}={v:.0f}" for n, v in s["rss"].items() if v is not None)
        print(f"soak: {s['t']:7.0f} s wall, sim {_f(s['sim_time_s'], '{:.0f}')} s, RSS MB {rss}",
              file=sys.stderr, flush=True)

    try:
        doc = soak(args.scenario, args.minutes, args.sample_every, args.warmup,
                   view=not args.no_view, progress=progress)
    except BenchError as e:
        print(f"bench soak: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    print(json.dumps(doc, indent=2) if args.json else table(doc))
    return 0 if doc["ok"] else 1
