"""``boxpush bench world``: what the world simulator costs, per robot, and how many robots it carries.

Measured in one process (medians of repeated runs, ms of wall time on this machine):

* a physics step per robot (N robots driving in arcs, boxes, walls);
* a laser scan (361 beams, vectorised numpy ray casting) against the **baseline** of one pymunk
  ``segment_query`` per beam on the same scene (static pymunk shapes); both give the same ranges;
* a camera frame (320x240, one ray per column, composed as runs of rows) against the
  **baseline** of painting full-image masks layer by layer (``np.where``); both give the same
  image; and the frame with the default pixel noise;
* the whole world loop (physics + every sensor at the scenario's rates + encoding every message
  with the protocol codec, every camera rendered as if subscribed) for N robots: sim seconds per
  wall second. The largest N with a factor >= 1.0 is the robot count the world sustains in real
  time; the Zenoh puts themselves are not in this number (see ``--e2e``).

``--e2e`` also runs the real ``boxpush world`` process (``--realtime-factor 0``) for each N with a
router and a subscriber on every camera in this process, and reads the factor from the world's
clock messages, so Zenoh, the router and the subscriber share the 2 cores with the world.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from protocol import codec
from protocol.frames import compose
from world_sim import scenario as scenario_mod
from world_sim.sampler import Sampler
from world_sim.sensors import camera as cam
from world_sim.sensors.laser import true_ranges
from world_sim.world import World

DEFAULT_COUNTS = (1, 4, 8, 16, 24, 32, 48)
SPACING_M = 2.5


def scenario_toml(n_robots: int, seed: int = 1) -> str:
    """A world with ``n_robots`` on a 2.5 m grid, a box beside every other robot, dense defaults."""
    cols = math.ceil(math.sqrt(n_robots))
    rows = math.ceil(n_robots / cols)
    w, d = cols * SPACING_M + 1.0, rows * SPACING_M + 1.0
    lines = [f'name = "bench{n_robots}"', f"seed = {seed}",
             f"[arena]\nwidth_m = {w}\ndepth_m = {d}",
             "[robot_defaults.laser]\nmixed_prob = 0.3\ndropout_prob = 0.005",
             "[robot_defaults.camera]\npixel_noise_sigma = 2.0\nbrightness_sigma = 0.03"]
    for i in range(n_robots):
        x, y = 1.0 + (i % cols) * SPACING_M, 1.0 + (i // cols) * SPACING_M
        lines.append(f'[[robots]]\nid = "r{i + 1}"\npose = [{x}, {y}, {0.3 * i:.3f}]')
        if i % 2 == 0:
            lines.append(f'[[boxes]]\nid = "b{i + 1}"\npose = [{x + 1.25}, {y + 1.2}, {0.5 * i:.3f}]')
    return "\n".join(lines) + "\n"


def _median_ms(fn, reps: int) -> float:
    fn()
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times) * 1e3


def _arcs(w: World, i: int) -> None:
    if i % 10 == 0:  # a command every 0.1 s, as a robot process would send
        for k, rid in enumerate(w.robots):
            w.command(rid, 0.2 + 0.02 * (k % 5), 0.3)


def physics_ms_per_robot(n: int, reps: int) -> float:
    w = World(scenario_mod.loads(scenario_toml(n)))

    def block():
        for i in range(20):
            _arcs(w, i)
            w.step()

    return _median_ms(block, reps) / 20 / n


def _pymunk_space(scene):
    """The scene as static pymunk shapes: zero-radius wall segments, box polygons, robot discs."""
    import pymunk

    space = pymunk.Space()
    sb = space.static_body
    shapes = [pymunk.Segment(sb, wl.start, wl.end, 0.0) for wl in scene.walls]
    shapes += [pymunk.Poly(sb, [tuple(c) for c in b.corners()]) for b in scene.boxes]
    discs = [pymunk.Circle(sb, r.radius_m, r.pose[:2]) for r in scene.robots]
    space.add(*shapes, *discs)
    return space, discs


def _pymunk_scan(space_discs, pose, spec) -> np.ndarray:
    """Baseline: one pymunk ray query per beam, skipping the disc the laser sits in."""
    import pymunk

    space, discs = space_discs
    own = {d for d in discs if math.dist(d.offset, pose[:2]) < d.radius}
    out = np.full(spec.n_beams, np.inf)
    x, y, t = pose
    for i, a in enumerate(spec.angles):
        end = (x + spec.range_max_m * math.cos(t + a), y + spec.range_max_m * math.sin(t + a))
        hits = [h for h in space.segment_query((x, y), end, 0.0, pymunk.ShapeFilter())
                if h.shape not in own]
        if hits:
            out[i] = min(h.alpha for h in hits) * spec.range_max_m
    return out


def _mask_paint(pose, scene, spec) -> np.ndarray:
    """Baseline compositor: one full-image mask per layer, surface and label, far to near."""
    bearings = cam.column_bearings(spec)
    dirs = cam.ray_directions(pose[2], bearings)
    L = cam._nearest_layers(np.array(pose[:2]), dirs, bearings, scene.geometry, spec)
    surf, label, backdrop, floor = cam._colours(L, scene.geometry.label_names, 1.0)
    _, fy, _, cy = cam.intrinsics(spec)
    h = spec.mount_height_m
    rows = np.arange(spec.height, dtype=float)[:, None]
    img = np.where((rows > cy)[..., None], floor, backdrop).astype(np.uint8)
    img = np.repeat(img, spec.width, axis=1)
    f = fy / L.depth
    for k in range(L.depth.shape[1] - 1, -1, -1):
        top, foot = cy - f[:, k] * (L.top_z[:, k] - h), cy + f[:, k] * h
        m = L.valid[:, k] & (rows >= top) & (rows < foot)
        img = np.where(m[..., None], surf[None, :, k], img)
        l0 = cy - f[:, k] * (L.label_z1[:, k] - h)
        l1 = cy - f[:, k] * (L.label_z0[:, k] - h)
        m = (L.label[:, k] >= 0) & (rows >= l0) & (rows < l1)
        img = np.where(m[..., None], label[None, :, k], img)
    return img


def sensor_costs(reps: int) -> dict:
    sc = scenario_mod.load(scenario_mod.DENSE_SCENARIO)
    w = World(sc)
    scene = w.scene()
    r = sc.robots[4]
    lpose = compose(scene.robots[4].pose, r.laser_mount)
    cpose = compose(scene.robots[4].pose, r.camera_mount)
    spec = r.laser
    exact = true_ranges(lpose, scene, spec)
    pm = _pymunk_space(scene)
    base = _pymunk_scan(pm, lpose, spec)
    agree = float(np.nanmax(np.abs(np.where(np.isfinite(exact), exact, 0)
                                   - np.where(np.isfinite(base), base, 0))))
    rng = np.random.default_rng(0)
    from world_sim.sensors.laser import simulate_scan
    scan_ms = _median_ms(lambda: simulate_scan(lpose, scene, spec, rng), reps)
    scan_base_ms = _median_ms(lambda: _pymunk_scan(pm, lpose, spec), max(3, reps // 10))
    clean = cam.CameraSpec()
    same = bool(np.array_equal(cam.render_camera(cpose, scene, clean, rng),
                               _mask_paint(cpose, scene, clean)))
    frame_ms = _median_ms(lambda: cam.render_camera(cpose, scene, clean, rng), reps)
    frame_base_ms = _median_ms(lambda: _mask_paint(cpose, scene, clean), reps)
    noisy_ms = _median_ms(lambda: cam.render_camera(cpose, scene, r.camera, rng), reps)
    return {"scan_ms": scan_ms, "scan_baseline_pymunk_ms": scan_base_ms,
            "scan_speedup": scan_base_ms / scan_ms, "scan_max_diff_m": agree,
            "frame_ms": frame_ms, "frame_baseline_masks_ms": frame_base_ms,
            "frame_speedup": frame_base_ms / frame_ms, "frame_identical_to_baseline": same,
            "frame_with_noise_ms": noisy_ms}


def loop_factor(n: int, sim_s: float) -> tuple[float, float]:
    """Sim seconds per wall second and per CPU second of the full world loop, every camera
    rendered. On a shared machine the CPU figure is what one free core would give."""
    w = World(scenario_mod.loads(scenario_toml(n)))
    s = Sampler(w)
    steps = round(sim_s / w.step_s)
    t, c = time.perf_counter(), time.process_time()
    for i in range(steps):
        _arcs(w, i)
        w.step()
        got = s.sample()
        for msg in (*got.encoders, *got.scans, *got.frames):
            codec.encode(msg)
        if got.truth is not None:
            codec.encode(got.truth)
    return sim_s / (time.perf_counter() - t), sim_s / (time.process_time() - c)


def e2e_factor(n: int, sim_s: float) -> tuple[float, float]:
    """Run `boxpush world` over a router with a subscriber on every camera (each frame decoded).
    Returns the median measured factor of the world's clock (first quarter dropped) and the
    fraction of the expected camera frames that arrived."""
    import zenoh

    from fleet.launch import die_with_parent
    from protocol import keys
    from protocol.session import make_config

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"bench{n}.toml"
        path.write_text(scenario_toml(n))
        import socket
        with socket.socket() as sk:
            sk.bind(("127.0.0.1", 0))
            port = sk.getsockname()[1]
        ep = f"tcp/127.0.0.1:{port}"
        env = {**os.environ, "BOXPUSH_LOG": "WARNING"}
        cmd = [sys.executable, "-m", "fleet.cli"]
        router = subprocess.Popen([*cmd, "router", "--listen", ep], env=env,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                  preexec_fn=die_with_parent)
        world = None
        try:
            time.sleep(1.0)
            factors, frames = [], [0]
            lock = threading.Lock()

            def on_frame(sample):
                codec.decode(sample.payload.to_bytes())
                with lock:
                    frames[0] += 1

            def on_clock(sample):
                factors.append(codec.decode(sample.payload.to_bytes()).measured_factor)

            with zenoh.open(make_config(connect=[ep], connect_timeout_s=10)) as s:
                subs = [s.declare_subscriber("boxpush/default/world/robots/*/camera", on_frame),
                        s.declare_subscriber(keys.clock("default"), on_clock)]
                world = subprocess.Popen([*cmd, "world", "--scenario", str(path), "--connect", ep,
                                          "--realtime-factor", "0", "--duration", str(sim_s)],
                                         env=env, stdout=subprocess.DEVNULL,
                                         stderr=subprocess.DEVNULL, preexec_fn=die_with_parent)
                world.wait(600)
                for sub in subs:
                    sub.undeclare()
            tail = factors[len(factors) // 4:] or [0.0]
            expected = sum(r.camera.rate_hz for r in scenario_mod.loads(path.read_text()).robots)
            return statistics.median(tail), frames[0] / (expected * sim_s)
        finally:
            for p in (world, router):
                if p is not None and p.poll() is None:
                    p.terminate()
                    try:
                        p.wait(10)
                    except subprocess.TimeoutExpired:
                        p.kill()
                        p.wait()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robots", type=int, nargs="+", default=list(DEFAULT_COUNTS),
                        metavar="N", help=f"robot counts to try (default {DEFAULT_COUNTS})")
    parser.add_argument("--sim-s", type=float, default=2.0, help="sim seconds per loop run")
    parser.add_argument("--reps", type=int, default=50, help="repetitions per micro benchmark")
    parser.add_argument("--e2e", action="store_true",
                        help="also run the real world process over Zenoh with camera subscribers")
    parser.add_argument("--json", action="store_true", help="print a JSON document")


def run(args: argparse.Namespace) -> int:
    counts = sorted(set(args.robots))
    sensors = sensor_costs(args.reps)
    rows = []
    for n in counts:
        wall, cpu = loop_factor(n, args.sim_s)
        row = {"robots": n, "physics_ms_per_robot": physics_ms_per_robot(n, max(5, args.reps // 5)),
               "loop_factor": wall, "loop_factor_cpu": cpu}
        if args.e2e:
            row["e2e_factor"], row["e2e_frames_received"] = e2e_factor(n, max(args.sim_s, 5.0))
        rows.append(row)
    best = max((r["robots"] for r in rows if r["loop_factor"] >= 1.0), default=0)
    best_cpu = max((r["robots"] for r in rows if r["loop_factor_cpu"] >= 1.0), default=0)
    doc = {"machine_cpus": os.cpu_count(), "load_average_1min": os.getloadavg()[0],
           "sensors": sensors, "counts": rows, "max_robots_realtime_loop": best,
           "max_robots_realtime_loop_cpu": best_cpu}
    if args.e2e:
        doc["max_robots_realtime_e2e"] = max(
            (r["robots"] for r in rows if r["e2e_factor"] >= 1.0), default=0)
    if args.json:
        print(json.dumps(doc, indent=2))
        return 0
    s = sensors
    print("sensor costs (median ms, dense scenario)")
    print(f"  scan 361 beams      {s['scan_ms']:8.3f}   baseline pymunk per beam "
          f"{s['scan_baseline_pymunk_ms']:8.3f}   x{s['scan_speedup']:.0f}   "
          f"(max diff {s['scan_max_diff_m']:.1e} m)")
    print(f"  camera 320x240      {s['frame_ms']:8.3f}   baseline full-image masks "
          f"{s['frame_baseline_masks_ms']:7.3f}   x{s['frame_speedup']:.1f}   "
          f"(identical: {s['frame_identical_to_baseline']})")
    print(f"  camera + noise      {s['frame_with_noise_ms']:8.3f}")
    print()
    head = f"{'robots':>6} {'physics ms/robot/step':>22} {'loop sim/wall':>14} {'sim/cpu':>8}"
    print(head + (f" {'e2e sim/wall':>13} {'frames recv':>11}" if args.e2e else ""))
    for r in rows:
        line = (f"{r['robots']:>6} {r['physics_ms_per_robot']:>22.4f} {r['loop_factor']:>14.2f} "
                f"{r['loop_factor_cpu']:>8.2f}")
        print(line + (f" {r['e2e_factor']:>13.2f} {r['e2e_frames_received']:>10.0%}"
                      if args.e2e else ""))
    print(f"\nlargest robot count at real-time factor >= 1 (loop, every camera rendered): {best} "
          f"by wall time, {best_cpu} by CPU time (1-min load average "
          f"{doc['load_average_1min']:.1f} on {doc['machine_cpus']} CPUs)")
    if args.e2e:
        print(f"largest robot count at real-time factor >= 1 (world process over Zenoh, every "
              f"camera subscribed): {doc['max_robots_realtime_e2e']}")
    return 0
