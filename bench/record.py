"""``boxpush bench record``: does ``boxpush record`` keep up with a fleet, and what does it cost?

Real processes on 127.0.0.1: a router, ``boxpush record`` (started and ready before anyone
else, so it hears every message from the first), the coordinator, one process per robot, and
the world, which starts once they are all up and runs ``--duration`` sim seconds at
``--realtime-factor`` (default scenarios/dense.toml: 8 robots, cameras 320x240 at 10 Hz, scans
10 Hz, encoders 50 Hz, at realtime factor 1). Then the recorder gets SIGINT and closes its file.

Figures:

* **loss**, per key kind (protocol.keys.parse: ``camera``, ``scan``, ``tick``, ``ack``, ...):
  every message carries ``seq``, from 0 and +1 per message on its key, so a key's published
  count is its highest recorded ``seq`` + 1; recorded is how many distinct ``seq`` the file
  holds for it (read back with the ``mcap`` library's StreamReader, never through the
  recorder's code); lost is the difference; duplicates are repeated ``seq``;
* **CPU**: the recorder's user + system seconds (/proc/<pid>/stat, every thread) over the wall
  time from the first tick at 1 s sim to the end of the run, as a share of one core (target
  < 5 %); the other processes' too; Beside it runs a baseline, in the same run: a Python
  Zenoh subscriber on the same keys that only takes each sample's key and bytes
  (bench/bare_subscriber.py); the recorder's CPU is also given as a ratio to it, which the
  machine's load moves far less than the share itself;
* **file**: size, and MB per wall second of the recorder's life; messages per second.

The machine is shared: the load average is printed with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from .latency import (BenchError, Children, Recorder, _port_open, free_port, machine_ticks,
                      sigterm_as_interrupt)

FLEET = "bench"
TARGET_CPU = 0.05
WARMUP_S = 1.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="scenarios/dense.toml", metavar="FILE",
                        help="scenario TOML")
    parser.add_argument("--duration", type=float, default=120.0, metavar="SIM_S",
                        help="sim seconds to run")
    parser.add_argument("--realtime-factor", type=float, default=1.0, metavar="X",
                        help="the world's realtime factor (0: as fast as possible)")
    parser.add_argument("--record-arg", action="append", default=[], metavar="ARG",
                        help="an extra argument for boxpush record, repeatable "
                             "(e.g. --record-arg=--camera-hz=10)")
    parser.add_argument("--keep", metavar="FILE", help="keep the recording here")
    parser.add_argument("--json", action="store_true", help="print a JSON document")


def seq_loss(path: Path) -> dict:
    """Per key kind: keys, published (highest seq + 1 per key), recorded (distinct seq),
    lost, duplicates, and payloads without a valid header; read with mcap's StreamReader."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    from protocol import keys
    from recording.channels import is_raw_topic
    from recording.header import BadHeader, read_header

    topics: dict[int, str] = {}
    seqs: dict[str, list[int]] = defaultdict(list)
    bad: dict[str, int] = defaultdict(int)
    truncated = ""
    with open(path, "rb") as f:
        try:
            for r in StreamReader(f).records:
                if isinstance(r, Channel):
                    topics[r.id] = r.topic
                elif isinstance(r, Message):
                    t = topics[r.channel_id]
                    if not is_raw_topic(t):
                        continue
                    try:
                        seqs[t].append(read_header(r.data).seq)
                    except BadHeader:
                        bad[t] += 1
        except McapError as e:
            truncated = f"{type(e).__name__}: {e}"
    kinds: dict[str, dict] = {}
    for key in set(seqs) | set(bad):
        try:
            kind = keys.parse(key).kind
        except keys.KeyError_:
            kind = "other"
        k = kinds.setdefault(kind, {"keys": 0, "published": 0, "recorded": 0, "lost": 0,
                                    "duplicates": 0, "malformed": 0})
        s = seqs.get(key, [])
        distinct = len(set(s))
        published = max(s) + 1 if s else 0
        k["keys"] += 1
        k["published"] += published
        k["recorded"] += distinct
        k["lost"] += published - distinct
        k["duplicates"] += len(s) - distinct
        k["malformed"] += bad.get(key, 0)
    return {"kinds": dict(sorted(kinds.items())), "truncated": truncated}


def _wait_for(cond, timeout_s: float, what: str, kids: Children) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        dead = kids.dead()
        if dead:
            raise BenchError(f"{dead[0].name} exited early:\n{dead[0].tail()}")
        if time.monotonic() > deadline:
            raise BenchError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(0.05)


def measure(scenario: str, duration_s: float, realtime_factor: float, record_args=(),
            keep: str | None = None) -> dict:
    from fleet.launch import robot_configs
    from protocol.session import make_config, open_session
    from world_sim.scenario import load

    sc = load(scenario)
    robot_ids = list(sc.robot_ids)
    tmp = Path(tempfile.mkdtemp(prefix="boxpush-bench-record-"))
    out = tmp / "run.mcap"
    kids = Children(tmp / "logs")
    doc: dict = {"scenario": scenario, "robots": len(robot_ids), "duration_s": duration_s,
                 "realtime_factor": realtime_factor, "record_args": list(record_args),
                 "loadavg_start": list(os.getloadavg()), "cpu_count": os.cpu_count()}
    ok = False
    try:
        port = free_port()
        ep = f"tcp/127.0.0.1:{port}"
        common = ["--connect", ep, "--fleet", FLEET]
        kids.boxpush("router", "router", "router", "--listen", ep, "--fleet", FLEET)
        _wait_for(lambda: _port_open(port), 30, "the router", kids)
        # (role "coordinator": Children.stop_all's order ends it with the coordinator)
        rec = kids.boxpush("recorder", "coordinator", "record", str(out), *common, *record_args)
        _wait_for(lambda: "recording" in rec.log_path.read_text(errors="replace"), 60,
                  "the recorder", kids)
        # The baseline, in the same run: a subscriber to the same keys that does nothing.
        bare = kids.start("bare", "coordinator", [sys.executable, "-m", "bench.bare_subscriber",
                                                  "--connect", ep, f"boxpush/{FLEET}/**"])
        _wait_for(lambda: "ready" in bare.log_path.read_text(errors="replace"), 60,
                  "the baseline subscriber", kids)
        rec_t0 = time.monotonic()
        with open_session(make_config(connect=[ep], connect_timeout_s=20.0, env={})) as session:
            heard = Recorder(session, FLEET, robot_ids, latency=False)
            kids.boxpush("coordinator", "coordinator", "coordinator", *common)
            configs = robot_configs(sc, robot_ids, tmp / "robots")
            for rid in robot_ids:
                kids.boxpush(f"robot-{rid}", "robot", "robot", str(configs[rid]), *common)
            wanted = {"coordinator/coordinator", *(f"robot/{r}" for r in robot_ids)}
            _wait_for(lambda: wanted <= heard.up(), 240, "the robots and the coordinator", kids)
            kids.boxpush("world", "world", "world", "--scenario", scenario, "--realtime-factor",
                         str(realtime_factor), "--duration", str(duration_s), "--hold",
                         "--await", "coordinator/coordinator", "--await", "robot/*", *common)
            _wait_for(lambda: heard.sim_time >= WARMUP_S, 240, "the world's first second", kids)
            cpu0, wall0, mach0 = kids.cpu(), time.monotonic(), machine_ticks()
            sim0 = heard.sim_time
            cap = wall0 + (3 * duration_s / realtime_factor + 60 if realtime_factor > 0
                           else 20 * duration_s + 120)
            _wait_for(lambda: heard.sim_time >= duration_s - 1e-6 or time.monotonic() > cap,
                      cap - wall0 + 10, "the end of the run", kids)
            cpu1, wall1, mach1 = kids.cpu(), time.monotonic(), machine_ticks()
            doc["reached_s"] = heard.sim_time
            doc["factor"] = (heard.sim_time - sim0) / (wall1 - wall0)
            heard.close()
        time.sleep(2.0)  # the last acks and map updates
        rec.proc.send_signal(2)  # SIGINT: the recorder closes its file
        try:
            rec.proc.wait(60)
        except Exception:
            raise BenchError("the recorder did not end within 60 s of SIGINT") from None
        rec_wall = time.monotonic() - rec_t0
        window = wall1 - wall0
        cpu = {c: round(cpu1[c] - cpu0[c], 3) for c in cpu1
               if cpu1.get(c) is not None and cpu0.get(c) is not None}
        rec_cpu, bare_cpu = cpu.get("recorder"), cpu.get("bare")
        size = out.stat().st_size
        doc.update({
            "window_wall_s": window, "cpu_s": cpu,
            "recorder_core_share": None if rec_cpu is None else rec_cpu / window,
            "baseline_core_share": None if bare_cpu is None else bare_cpu / window,
            "recorder_over_baseline": (rec_cpu / bare_cpu if rec_cpu is not None and bare_cpu
                                       else None),
            "recorder_returncode": rec.proc.returncode,
            "recorder_summary": rec.tail(1),
            "machine_busy": ((mach1[0] - mach0[0]) / (mach1[1] - mach0[1])
                             if mach1[1] > mach0[1] else None),
            "file_bytes": size, "recorder_wall_s": rec_wall, "mb_per_s": size / 1e6 / rec_wall,
            **seq_loss(out)})
        if keep:
            shutil.copyfile(out, keep)
            doc["kept"] = keep
        ok = True
    finally:
        kids.stop_all()
        doc["loadavg_end"] = list(os.getloadavg())
        if ok:
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            print(f"bench record: logs kept in {kids.log_dir}", file=sys.stderr)
    return doc


def table(doc: dict) -> str:
    la0, la1 = doc["loadavg_start"], doc["loadavg_end"]
    lines = [f"boxpush bench record: {Path(doc['scenario']).name} ({doc['robots']} robots), "
             f"{doc['duration_s']:g} s sim at realtime factor {doc['realtime_factor']:g} "
             f"(reached {doc['reached_s']:.1f} s, factor {doc['factor']:.3f}); record args "
             f"{' '.join(doc['record_args']) or '(defaults)'}",
             "",
             f"{'kind':<12}{'keys':>5}{'published':>11}{'recorded':>10}{'lost':>7}{'dup':>6}"
             f"{'bad':>6}", "-" * 57]
    tot = defaultdict(int)
    for kind, k in doc["kinds"].items():
        lines.append(f"{kind:<12}{k['keys']:>5}{k['published']:>11}{k['recorded']:>10}"
                     f"{k['lost']:>7}{k['duplicates']:>6}{k['malformed']:>6}")
        for f in ("keys", "published", "recorded", "lost", "duplicates", "malformed"):
            tot[f] += k[f]
    lines += ["-" * 57,
              f"{'all':<12}{tot['keys']:>5}{tot['published']:>11}{tot['recorded']:>10}"
              f"{tot['lost']:>7}{tot['duplicates']:>6}{tot['malformed']:>6}", ""]
    share = doc["recorder_core_share"]
    lines.append(f"recorder CPU: {100 * share:.2f} % of one core over {doc['window_wall_s']:.1f} s "
                 f"wall (target < {100 * TARGET_CPU:g} %: {'met' if share < TARGET_CPU else 'NOT met'})")
    base = doc.get("baseline_core_share")
    if base is not None:
        lines.append(f"baseline (a Python Zenoh subscriber on the same keys that only takes each "
                     f"sample's bytes): {100 * base:.2f} % of one core; recorder / baseline "
                     f"{doc['recorder_over_baseline']:.2f}")
    others = ", ".join(f"{k} {v / doc['window_wall_s']:.2f}" for k, v in sorted(doc["cpu_s"].items())
                       if k not in ("recorder", "bare"))
    lines.append(f"others, cores: {others}")
    lines.append(f"file: {doc['file_bytes'] / 1e6:.1f} MB, {doc['mb_per_s']:.2f} MB/s over the "
                 f"recorder's {doc['recorder_wall_s']:.1f} s; "
                 f"{tot['recorded'] / doc['recorder_wall_s']:.0f} raw messages/s")
    lines.append(f"recorder: exit {doc['recorder_returncode']}; {doc['recorder_summary']}")
    if doc["truncated"]:
        lines.append(f"FILE TRUNCATED: {doc['truncated']}")
    mb = doc.get("machine_busy")
    lines.append(f"{doc['cpu_count']} CPUs, {'-' if mb is None else f'{100 * mb:.0f}'} % busy "
                 f"during the run; load average {la0[0]:.2f} {la0[1]:.2f} {la0[2]:.2f} at the "
                 f"start, {la1[0]:.2f} {la1[1]:.2f} {la1[2]:.2f} at the end")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from protocol.errors import SetupError
    from world_sim.scenario import load

    if not args.duration > 0:
        raise SetupError("--duration must be > 0")
    if args.realtime_factor < 0:
        raise SetupError("--realtime-factor must be >= 0")
    try:
        load(args.scenario)
    except (OSError, ValueError) as e:
        raise SetupError(f"scenario {args.scenario}: {e}") from None
    sigterm_as_interrupt()
    try:
        doc = measure(args.scenario, args.duration, args.realtime_factor, args.record_arg,
                      args.keep)
    except BenchError as e:
        print(f"boxpush bench record: {e}", file=sys.stderr)
        return 1
    print(json.dumps(doc, indent=2) if args.json else table(doc))
    return 0 if doc["recorder_returncode"] == 0 and not doc["truncated"] else 1
