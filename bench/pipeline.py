"""``boxpush bench pipeline``: what each stage of a robot's perception pipeline costs.

Medians (and 90th percentiles) of wall time over repeated calls in this process, on inputs from
the world's sensor models:

* ``odometry``: one :func:`robots.odometry.odometry_step` (pose and covariance), against the
  **baseline** of the paper's update alone (no covariance);
* ``blob``: :meth:`robots.blob.BlobDetector.detect` on 320x240 and 640x480 frames of a box with
  two labels in view (four calibrated colours), and on frames with no label; **baseline**: the
  paper's search as it stands, a full-frame SSD template match per colour
  (``cv2.matchTemplate``) on the same hue image, without our region of interest or blob step;
* ``laser``: :func:`robots.laser_box.fit_box` on a 361-beam scan of the box at 3 m, two faces in
  view, against the **baseline** of :func:`robots.two_point.paper_two_point` on the same scan.

Targets (issue 4): blob detection <= 1.5 ms at 320x240, a laser fit <= 1 ms. The machine is
shared: run it on an idle machine for the figures (``os.getloadavg`` is printed with them).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

import cv2
import numpy as np

from protocol.messages import DEFAULT_FACE_COLOURS
from robots import label_calibration
from robots.blob import BlobDetector
from robots.box_model import BoxShape
from robots.laser_box import fit_box
from robots.odometry import OdometryParams, odometry_step, paper_midpoint_step
from robots.scan_outline import ScanView
from robots.two_point import paper_two_point
from world_sim.scene import Box, Scene, arena_walls
from world_sim.sensors.camera import CameraSpec, intrinsics, render_camera
from world_sim.sensors.laser import LaserSpec, simulate_scan

TARGETS_MS = {"blob 320x240": 1.5, "laser 361 beams": 1.0}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--repeat", type=int, default=300, help="timed calls per stage (default 300)")
    parser.add_argument("--json", action="store_true", help="print a JSON document")


def timed(fn, repeat: int) -> dict:
    """Median and 90th percentile of ``fn()`` in microseconds, after a short warm-up."""
    for _ in range(min(20, repeat)):
        fn()
    ts = np.empty(repeat)
    for i in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts[i] = time.perf_counter() - t0
    return {"median_us": float(np.median(ts) * 1e6), "p90_us": float(np.percentile(ts, 90) * 1e6)}


def paper_search(detector: BlobDetector, image) -> list:
    """The baseline: the 2008 search, one full-frame SSD template match per colour."""
    hue = detector.hue_codes(image)
    best = []
    for mdl, lut, _ in detector._prepared:
        ssd = cv2.matchTemplate(cv2.LUT(hue, lut), mdl.template, cv2.TM_SQDIFF)
        best.append(cv2.minMaxLoc(ssd)[2])
    return best


def frames(width: int, height: int) -> tuple[np.ndarray, np.ndarray, float, float]:
    """A frame with a box (red and yellow labels in view) and one with no label."""
    spec = CameraSpec(width=width, height=height, pixel_noise_sigma=2.0)
    fx, _, cx, _ = intrinsics(spec)
    walls = arena_walls(12.0, 10.0, origin=(-6.0, -5.0))
    rng = np.random.default_rng(3)
    box = Box(pose=(2.5, 0.2, math.pi + 0.6))
    seen = render_camera((0, 0, 0), Scene(walls=walls, boxes=(box,)), spec, rng)
    empty = render_camera((0, 0, math.pi), Scene(walls=walls, boxes=(box,)), spec, rng)
    return seen, empty, fx, cx


def measure(repeat: int) -> dict:
    rows = []

    def row(stage, size, ours, base=None, base_name=""):
        r = {"stage": stage, "size": size, **ours, "baseline": base_name}
        if base is not None:
            r["baseline_median_us"] = base["median_us"]
            r["ratio"] = ours["median_us"] / base["median_us"]
        target = TARGETS_MS.get(f"{stage} {size}")
        if target is not None:
            r["target_ms"] = target
            r["met"] = bool(ours["median_us"] <= 1000 * target)
        rows.append(r)

    params = OdometryParams(0.3, 1e-5, 1e-5)
    pose, P = np.array([1.0, 2.0, 0.3]), np.diag([1e-4, 1e-4, 1e-5])
    row("odometry", "1 step", timed(lambda: odometry_step(pose, P, 0.010, 0.012, params), 5 * repeat),
        timed(lambda: paper_midpoint_step(pose, 0.010, 0.012, 0.3), 5 * repeat), "paper update")

    detector = label_calibration.load().detector(DEFAULT_FACE_COLOURS)
    for w, h in ((320, 240), (640, 480)):
        seen, empty, fx, cx = frames(w, h)
        n = len(detector.detect(seen, fx, cx))
        if n == 0 or detector.detect(empty, fx, cx):
            raise RuntimeError("the benchmark frames are not what they should be")
        base = timed(lambda: paper_search(detector, seen), repeat)
        row("blob", f"{w}x{h}", timed(lambda: detector.detect(seen, fx, cx), repeat), base,
            "paper full-frame SSD")
        row("blob", f"{w}x{h} no label", timed(lambda: detector.detect(empty, fx, cx), repeat),
            timed(lambda: paper_search(detector, empty), repeat), "paper full-frame SSD")

    spec = LaserSpec()
    box = (3.0 * math.cos(0.2), 3.0 * math.sin(0.2), 0.2 + math.pi + math.radians(40))
    ranges = simulate_scan((0, 0, 0), Scene(boxes=(Box(pose=box),)), spec, np.random.default_rng(4))
    ang = spec.angles
    win = (-0.15, 0.55)
    view = ScanView(ranges, ang, sigma_r=spec.sigma_m, range_max_m=spec.range_max_m)
    shape = BoxShape(length_m=1.0, width_m=0.5)
    if fit_box(view, shape, win, "red") is None:
        raise RuntimeError("the benchmark scan gives no fit")
    row("laser", "361 beams",
        timed(lambda: fit_box(view, shape, win, "red"), repeat),
        timed(lambda: paper_two_point(view, shape, win), repeat),
        "paper two-point")
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return {"repeat": repeat, "cpu_count": os.cpu_count(), "loadavg": list(load), "rows": rows}


def table(res: dict) -> str:
    head = (f"{'stage':<9} {'size':<18} {'median':>9} {'p90':>9}  {'baseline':<21} "
            f"{'median':>9} {'ratio':>6}  {'target':>7} {'met':>4}")
    lines = [head, f"{'':<9} {'':<18} {'us':>9} {'us':>9}  {'':<21} {'us':>9}", "-" * len(head)]
    for r in res["rows"]:
        base = f"{r['baseline_median_us']:9.1f} {r['ratio']:6.2f}" if "ratio" in r else " " * 16
        tgt = f"{r['target_ms']:5.1f}ms {'yes' if r['met'] else 'NO':>4}" if "target_ms" in r else ""
        lines.append(f"{r['stage']:<9} {r['size']:<18} {r['median_us']:9.1f} {r['p90_us']:9.1f}  "
                     f"{r['baseline']:<21} {base}  {tgt}")
    la = res["loadavg"]
    lines.append(f"\n{res['repeat']} timed calls per stage; {res['cpu_count']} CPUs, load average "
                 f"{la[0]:.2f} {la[1]:.2f} {la[2]:.2f} (figures need an idle machine)")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    if args.repeat < 10:
        raise SystemExit("--repeat: needs at least 10 timed calls")
    res = measure(args.repeat)
    print(json.dumps(res, indent=2) if args.json else table(res))
    return 0
