"""``boxpush bench fuzz``: malformed payloads on every key a fleet process subscribes to.

A real fleet (bench/live.py: router, world with ``--test-commands``, coordinator, one process
per robot and, unless ``--no-view``, ``boxpush view``) runs ``--scenario`` at
``--realtime-factor`` (default 1). The keys come from protocol/subscriptions.py, the table a
test holds against the processes' own subscribers: for every payload kind some process decodes,
one concrete key (the first robot's id where a robot id goes, ``fuzz`` for a box or goal id).
Kinds whose key names a box or a goal (``map_box``, ``goal``, ``goal_status``) get a new id for
every payload (``fuzz0``, ``fuzz1``, ...): whatever a process keeps per id must not grow with
malformed payloads. For each such key this bench publishes ``--per-key`` payloads (default
10,000) from
bench/mutate.py, every one refused by ``protocol.codec.decode`` for that key's message type,
interleaved across the keys, reliably with congestion control ``block`` (none is dropped on the
way): each fixed key through its own publisher, the new ids by ``session.put``, once a publisher
on each key matches every receiver.

**How the counts are read.** Every process answers ``get boxpush/<fleet>/stats/<role>/<id>``
(docs/protocol.md, Statistics) with its rejected payloads by kind; a payload that does not
decode is counted under the schema its key carries. This bench reads every process's document
before the first payload and then until the counts stop changing (or match); **counted** for a
key and a receiver is the increase of that receiver's count for the key's schema (each
(process, schema) pair belongs to one fuzzed key: checked). Every receiver must have counted
every payload sent on the key, except one that reads through a ring buffer (the view's camera
frames: it keeps the newest and drops the rest under a burst), which must count at most what
was sent and at least one.

**Still working** afterwards, over ``--after`` wall seconds (default 10): every process alive
and answering its stats key, the world's sim time moving, every robot publishing poses, and
the map updating (FusedBox or BoxMap messages, or the coordinator's fused batches growing).
Exceptions inside handlers (``handler``, ``worker``, ``sink`` counts) must not grow.

Per key the report gives sent, counted per receiver, the run time; per process crashes and RSS
before, once half the payloads are sent, and after (a leak grows in the second half too; the
allocator's and Zenoh's buffers reach their high-water mark in the first); per mutation what
was sent; and what the generator left out as still valid.
``--per-key 300`` is the test suite's smoke (tests/bench/test_fuzz_bench.py).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from collections import Counter, defaultdict

import numpy as np

from protocol import keys
from protocol import messages as m
from protocol import subscriptions as subs

from .latency import BenchError, sigterm_as_interrupt
from .mutate import Tally, payloads
from .soak import machine, rss_mb

BUG_KINDS = ("handler", "worker", "sink")  # exceptions inside a process's own code
NEW_IDS = ("map_box", "goal", "goal_status")  # a new box or goal id for every payload


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from world_sim.scenario import DEFAULT_SCENARIO

    parser.add_argument("--per-key", type=int, default=10_000, metavar="N",
                        help="malformed payloads per key (default 10000)")
    parser.add_argument("--scenario", default=str(DEFAULT_SCENARIO), help="scenario TOML")
    parser.add_argument("--realtime-factor", type=float, default=1.0,
                        help="the fleet's realtime factor while fuzzed (default 1)")
    parser.add_argument("--seed", type=int, default=1, help="the generator's seed (default 1)")
    parser.add_argument("--warmup", type=float, default=15.0, metavar="S",
                        help="wall seconds the fleet runs before the first payload, so RSS "
                             "before is past the start-up (default 15)")
    parser.add_argument("--after", type=float, default=10.0, metavar="S",
                        help="wall seconds to watch the fleet work afterwards (default 10)")
    parser.add_argument("--settle-timeout", type=float, default=180.0, metavar="S",
                        help="longest wait for the counts to match (default 180)")
    parser.add_argument("--no-view", action="store_true", help="do not run boxpush view")
    parser.add_argument("--json", action="store_true", help="print a JSON document")


def processes(robot_ids: list[str], view: bool) -> dict[str, tuple[str, str | None, frozenset]]:
    """The fleet LiveFleet runs, as protocol.subscriptions.receivers wants it."""
    out = {"world": ("world", None, frozenset({"--test-commands"})),
           "coordinator": ("coordinator", None, frozenset())}
    for rid in robot_ids:
        out[f"robot-{rid}"] = ("robot", rid, frozenset())
    if view:
        out["view"] = ("view", None, frozenset())
    return out


def targets(fleet: str, robot_ids: list[str], view: bool) -> dict[str, dict]:
    """Key kind -> {key, cls, receivers} for every kind some process decodes."""
    procs = processes(robot_ids, view)
    out = {}
    for kind in subs.PAYLOAD_KINDS:
        key = subs.example_key(kind, fleet, robot_id=robot_ids[0], name="fuzz")
        rec = subs.receivers(key, fleet, procs)
        if not rec:
            continue
        schemas = {r.schema for r in rec}
        if len(schemas) != 1:
            raise BenchError(f"{key}: receivers disagree on its schema: {sorted(schemas)}")
        out[kind] = {"key": key, "cls": m.BY_SCHEMA[schemas.pop()], "receivers": rec}
    owners: dict[tuple[str, str], list[str]] = defaultdict(list)
    for kind, t in out.items():
        for r in t["receivers"]:
            owners[(r.name, r.schema)].append(kind)
    shared = {k: v for k, v in owners.items() if len(v) > 1}
    if shared:
        raise BenchError(f"a process counts one schema for several fuzzed keys: {shared}")
    return out


class Watch:
    """Counts, per key kind and robot, what the fleet publishes (to tell it still works)."""

    def __init__(self, session, fleet: str) -> None:
        self.lock = threading.Lock()
        self.counts: Counter = Counter()

        def cb(sample) -> None:
            try:
                k = keys.parse(str(sample.key_expr))
            except keys.KeyError_:
                return
            with self.lock:
                self.counts[k.kind] += 1
                if k.kind == "pose":
                    self.counts[f"pose/{k.ident}"] += 1

        self.subs = [session.declare_subscriber(e, cb) for e in (
            keys.all_robots(fleet, "pose"), keys.map_(fleet), keys.all_map_boxes(fleet))]

    def snapshot(self) -> Counter:
        with self.lock:
            return Counter(self.counts)

    def close(self) -> None:
        for s in self.subs:
            try:
                s.undeclare()
            except Exception:
                pass


def _rejected(docs: dict[str, dict]) -> dict[str, Counter]:
    return {n: Counter(d.get("rejected", {})) for n, d in docs.items()}


def _wait_matching(pubs: dict, timeout_s: float) -> list[str]:
    deadline = time.monotonic() + timeout_s
    while True:
        missing = [k for k, p in pubs.items() if not p.matching_status.matching]
        if not missing or time.monotonic() > deadline:
            return missing
        time.sleep(0.05)


def fuzz(scenario: str, per_key: int, *, realtime_factor: float = 1.0, seed: int = 1,
         view: bool = True, after_s: float = 10.0, settle_timeout_s: float = 180.0,
         warmup_s: float = 15.0, progress=None) -> dict:
    """Run the fuzz (module doc) and return its report."""
    import zenoh

    from .live import LiveFleet

    doc: dict = {"scenario": scenario, "per_key": per_key, "seed": seed,
                 "realtime_factor": realtime_factor, "machine": machine(),
                 "loadavg_start": list(os.getloadavg())}
    with LiveFleet(scenario, realtime_factor=realtime_factor, fleet="fuzz", view=view,
                   test_commands=True) as f:
        tg = targets(f.fleet, f.robot_ids, view)
        watch = Watch(f.session, f.fleet)
        pubs = {kind: f.session.declare_publisher(
            t["key"], congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE) for kind, t in tg.items()}
        try:
            missing = _wait_matching(pubs, 20.0)
            if missing:
                raise BenchError(f"no subscriber matched the keys of {missing}")
            time.sleep(warmup_s)  # RSS before: after the start-up allocations
            pids = f.pids()
            rss0 = {n: rss_mb(p) for n, p in pids.items()}
            before = _rejected(f.stats(timeout_s=3.0))
            if set(before) != set(f.stats_keys()):
                raise BenchError(f"not every process answers its stats: {sorted(before)}")
            tallies = {kind: Tally() for kind in tg}
            gens = {kind: payloads(t["cls"], per_key,
                                   np.random.default_rng([seed, i]), tallies[kind])
                    for i, (kind, t) in enumerate(tg.items())}
            sent: Counter = Counter()
            sent_bytes: Counter = Counter()
            t0 = time.monotonic()
            last = t0
            block = zenoh.CongestionControl.BLOCK
            rss_half = {}
            for i in range(per_key):
                if i == per_key // 2:
                    rss_half = {n: rss_mb(p) for n, p in pids.items()}
                for kind, gen in gens.items():
                    _name, p = next(gen)
                    if kind in NEW_IDS:
                        f.session.put(subs.example_key(kind, f.fleet, f.robot_ids[0],
                                                       name=f"fuzz{i}"),
                                      p, congestion_control=block)
                    else:
                        pubs[kind].put(p)
                    sent[kind] += 1
                    sent_bytes[kind] += len(p)
                if progress is not None and time.monotonic() - last >= 5.0:
                    last = time.monotonic()
                    progress(f"fuzz: {i + 1}/{per_key} per key sent, "
                             f"{last - t0:.0f} s")
            send_s = time.monotonic() - t0
            expected: Counter = Counter()
            for kind, t in tg.items():
                for r in t["receivers"]:
                    if not r.latest_only:
                        expected[(r.name, r.schema)] += sent[kind]

            def delta(docs):
                now = _rejected(docs)
                return {n: now[n] - before.get(n, Counter()) for n in now}

            deadline = time.monotonic() + settle_timeout_s
            prev, stable_since = None, time.monotonic()
            while True:
                got = delta(f.stats(timeout_s=3.0))
                done = all(got.get(n, Counter())[s] >= v for (n, s), v in expected.items())
                if got != prev:
                    prev, stable_since = got, time.monotonic()
                if done or time.monotonic() > deadline or (
                        time.monotonic() - stable_since > 20.0) or f.dead():
                    break
                time.sleep(0.5)
            settle_s = time.monotonic() - t0 - send_s
            # still working?
            w0, s0 = watch.snapshot(), f.stats(timeout_s=3.0)
            time.sleep(after_s)
            w1, final = watch.snapshot(), f.stats(timeout_s=3.0)
            rss1 = {n: rss_mb(p) for n, p in pids.items()}
            crashed = f.dead()
        finally:
            for p in pubs.values():
                try:
                    p.undeclare()
                except Exception:
                    pass
            watch.close()
        got = {n: Counter(d.get("rejected", {})) - before.get(n, Counter())
               for n, d in final.items()}
    doc["children"] = f.children.summary()
    doc["send_s"], doc["settle_s"] = round(send_s, 2), round(settle_s, 2)
    doc["loadavg_end"] = list(os.getloadavg())
    per_key_doc = {}
    all_counted = True
    for kind, t in tg.items():
        rec = {}
        for r in t["receivers"]:
            c = got.get(r.name, Counter())[r.schema]
            ok = (1 <= c <= sent[kind]) if r.latest_only else c == sent[kind]
            all_counted &= ok
            rec[r.name] = {"counted": c, "latest_only": r.latest_only, "ok": ok}
        tl = tallies[kind]
        key = (t["key"].replace("/goals/fuzz", "/goals/fuzz<i>")
               .replace("/boxes/fuzz", "/boxes/fuzz<i>"))
        per_key_doc[kind] = {"key": key, "schema": t["cls"].SCHEMA, "sent": sent[kind],
                             "bytes": sent_bytes[kind], "receivers": rec,
                             "mutations": dict(sorted(tl.yielded.items())),
                             "decode_errors": dict(sorted(tl.by_error.items())),
                             "still_valid_left_out": sum(tl.still_valid.values()),
                             "codec_escapes": dict(tl.escaped)}
    doc["keys"] = per_key_doc
    bugs = {n: {k: v for k, v in c.items() if k in BUG_KINDS and v}
            for n, c in got.items()}
    bugs = {n: v for n, v in bugs.items() if v}
    sim0 = s0.get("world", {}).get("sim_time_s")
    sim1 = final.get("world", {}).get("sim_time_s")
    poses = {rid: w1[f"pose/{rid}"] - w0[f"pose/{rid}"] for rid in f.robot_ids}
    map_msgs = (w1["map"] + w1["map_box"]) - (w0["map"] + w0["map_box"])
    batches = (final.get("coordinator", {}).get("batches", 0)
               - s0.get("coordinator", {}).get("batches", 0))
    working = {"sim_time_s": [_r(sim0, 2), _r(sim1, 2)], "poses_per_robot": poses,
               "map_messages": map_msgs, "coordinator_batches": batches,
               "answering": sorted(final)}
    doc["after"] = working
    doc["processes"] = {n: {"rss_mb_before": _r(rss0.get(n)), "rss_mb_half": _r(rss_half.get(n)),
                            "rss_mb_after": _r(rss1.get(n)),
                            "crashed": any(c["name"] == n for c in crashed),
                            "other_rejections": {k: v for k, v in got.get(n, Counter()).items()
                                                 if not k.startswith("boxpush.") and v}}
                        for n in pids}
    doc["crashed"] = crashed
    doc["handler_errors"] = bugs
    doc["escapes"] = {k: v["codec_escapes"] for k, v in per_key_doc.items() if v["codec_escapes"]}
    still = (sim0 is not None and sim1 is not None and sim1 > sim0
             and all(v > 0 for v in poses.values()) and (map_msgs > 0 or batches > 0)
             and set(final) == set(f.stats_keys()))
    doc["still_working"] = still
    doc["all_counted"] = all_counted
    doc["ok"] = bool(all_counted and still and not crashed and not bugs and not doc["escapes"])
    return doc


def _r(v, nd: int = 1):
    return None if v is None else round(v, nd)


def table(doc: dict) -> str:
    m_ = doc["machine"]
    total = sum(k["sent"] for k in doc["keys"].values())
    lines = [f"fuzz: {doc['per_key']} malformed payloads per key on {len(doc['keys'])} keys "
             f"({total} in all) at a fleet running {doc['scenario']} at realtime factor "
             f"{doc['realtime_factor']:g}; sent in {doc['send_s']:.1f} s, counted "
             f"{doc['settle_s']:.1f} s later",
             f"machine: {m_['cpus']} CPUs ({m_['cpu']}), Linux {m_['kernel']}, Python "
             f"{m_['python']}, zenoh {m_['zenoh']}; load average "
             f"{' '.join(f'{x:.2f}' for x in doc['loadavg_start'])} at the start, "
             f"{' '.join(f'{x:.2f}' for x in doc['loadavg_end'])} at the end", "",
             f"{'key kind':<12} {'schema':<24} {'sent':>7} {'MB':>7}  counted by each receiver"]
    for kind, k in doc["keys"].items():
        rec = ", ".join(f"{n} {r['counted']}{'' if r['ok'] else ' (!)'}"
                        f"{' ring' if r['latest_only'] else ''}"
                        for n, r in k["receivers"].items())
        lines.append(f"{kind:<12} {k['schema']:<24} {k['sent']:>7} {k['bytes'] / 1e6:>7.1f}  "
                     f"{rec}")
    muts: Counter = Counter()
    for k in doc["keys"].values():
        muts.update(k["mutations"])
    left = sum(k["still_valid_left_out"] for k in doc["keys"].values())
    lines += ["", "mutations sent: " + ", ".join(f"{n} {v}" for n, v in sorted(muts.items())),
              f"generated but still valid (not sent): {left}", ""]
    a = doc["after"]
    lines.append(f"after: sim {a['sim_time_s'][0]} -> {a['sim_time_s'][1]} s, poses "
                 f"{a['poses_per_robot']}, map messages {a['map_messages']}, coordinator "
                 f"batches +{a['coordinator_batches']}")
    lines.append("RSS MB before -> half sent -> after: " + ", ".join(
        f"{n} {p['rss_mb_before']} -> {p['rss_mb_half']} -> {p['rss_mb_after']}"
        for n, p in doc["processes"].items()))
    lines.append(f"crashed: {[c['name'] for c in doc['crashed']] or 'none'}; handler errors: "
                 f"{doc['handler_errors'] or 'none'}; codec escapes: {doc['escapes'] or 'none'}; "
                 f"all counted: {doc['all_counted']}; still working: {doc['still_working']}; "
                 f"ok: {doc['ok']}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    sigterm_as_interrupt()
    if args.per_key < 1:
        print("bench fuzz: --per-key must be >= 1", file=sys.stderr)
        return 2
    try:
        doc = fuzz(args.scenario, args.per_key, realtime_factor=args.realtime_factor,
                   seed=args.seed, view=not args.no_view, after_s=args.after,
                   settle_timeout_s=args.settle_timeout, warmup_s=args.warmup,
                   progress=lambda s: print(s, file=sys.stderr, flush=True))
    except BenchError as e:
        print(f"bench fuzz: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    print(json.dumps(doc, indent=2) if args.json else table(doc))
    return 0 if doc["ok"] else 1
