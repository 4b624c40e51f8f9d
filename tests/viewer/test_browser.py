"""`boxpush view` in a real browser against a real fleet: headless Chromium (Debian's) driven by
Playwright loads the page while `boxpush fleet` pushes boxes (scenarios/push.toml, real time),
and the page must show what the fleet publishes on Zenoh: its robots where their poses say, the
coordinator's map boxes, a title that follows them, and a clicked robot's scan and camera."""

from __future__ import annotations

import logging
import math
import os
import re
import threading
import time
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
import pytest

from fleet.goal_cli import query_goals
from fleet.mapquery import query_map
from protocol import keys
from protocol import messages as m
from protocol.session import ErrorCounter, make_config, open_session, subscribe
from support import REPO, end_fleet_children, free_port, wait_port

pytestmark = pytest.mark.integration

CHROMIUM = "/usr/bin/chromium"
# Without the background-networking flags Chromium dials out at start, which this closed
# network refuses; the page itself is on 127.0.0.1 only.
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]
SCENARIO = REPO / "scenarios" / "push.toml"
TITLE = re.compile(r"^boxpush default: (\d+) robots, (\d+) boxes$")


def browser_or_skip():
    """Playwright's sync API, or a skip with the reason; under CI a missing browser fails."""
    missing = []
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        missing.append("the playwright package (pip install -e '.[test]')")
    if not os.access(CHROMIUM, os.X_OK):
        missing.append(f"{CHROMIUM} (apt-get install chromium; .ci/run installs it)")
    if missing:
        why = "the browser test needs " + " and ".join(missing)
        if os.environ.get("CI"):
            pytest.fail(why)
        pytest.skip(why)
    return sync_playwright


class Poses:
    """Every RobotPose on Zenoh, by robot: (stamp, x, y) in arrival order."""

    def __init__(self, session) -> None:
        self.lock = threading.Lock()
        self.by_robot: dict[str, list[tuple[float, float, float]]] = defaultdict(list)
        self.errors = ErrorCounter(logging.getLogger("test"))
        self.sub = subscribe(session, keys.all_robots("default", "pose"), m.RobotPose,
                             self._on, self.errors)

    def _on(self, msg: m.RobotPose, _key: str) -> None:
        with self.lock:
            self.by_robot[msg.robot_id].append((msg.stamp, msg.pose.x, msg.pose.y))

    def at(self, rid: str, stamp: float):
        with self.lock:
            return [p for p in self.by_robot[rid] if abs(p[0] - stamp) < 1e-3]

    def newest(self, rid: str) -> float:
        with self.lock:
            return self.by_robot[rid][-1][0]


def counts(title: str) -> tuple[int, int]:
    got = TITLE.match(title)
    assert got, f"title {title!r}"
    return int(got.group(1)), int(got.group(2))


def rows(page, table: str) -> list[dict]:
    """The data- attributes of each row of a table on the page."""
    return page.eval_on_selector_all(f"#{table} tbody tr", "rs => rs.map(r => ({...r.dataset}))")


def wait_for(what: str, fn, timeout_s: float, every_s: float = 0.2):
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        last = fn()
        if last:
            return last
        time.sleep(every_s)
    raise AssertionError(f"{what}: not within {timeout_s} s (last: {last!r})")


@pytest.fixture
def fleet_and_view(procs, tmp_path):
    """`boxpush view` on free ports, and a function that starts `boxpush fleet` (the test
    calls it once the page is up, so the page sees the map grow from nothing). Every process
    is ended by pid: Procs ends the two it started, and the fleet's children, which the fleet
    ends itself, are looked for and ended here too."""
    zport, hport = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    view = procs.boxpush("view", "view", "--connect", endpoint, "--http", f"127.0.0.1:{hport}",
                  "--scenario", str(SCENARIO), "--connect-timeout", "60")
    wait_port(hport, 20)

    def start_fleet():
        procs.boxpush("fleet", "fleet", "--port", str(zport), "--scenario", str(SCENARIO),
                      "--realtime-factor", "1", "--log-dir", str(tmp_path / "fleet-logs"))
        wait_port(zport, 20)

    try:
        yield endpoint, f"http://127.0.0.1:{hport}/", view, start_fleet
    finally:
        procs.stop_all()
        left = end_fleet_children(zport)
        assert not left, f"the fleet left children behind: {left}"


def check_robots(page, poses: Poses) -> None:
    """Three robots, the ids that publish poses on Zenoh, each where its pose put it: the page's
    pose is one the robot published (same stamp, same position to the page's 0.1 mm), and a
    recent one."""
    page.wait_for_function("document.title.includes(': 3 robots,')", timeout=90_000)
    shown = {r["robotId"] for r in rows(page, "robots")}
    assert shown == {"r1", "r2", "r3"}
    wait_for("poses from every robot", lambda: set(poses.by_robot) >= shown, 10)
    for r in rows(page, "robots"):
        stamp, x, y = float(r["stamp"]), float(r["x"]), float(r["y"])
        same = poses.at(r["robotId"], stamp)
        assert same, f"{r['robotId']}: no pose on Zenoh stamped {stamp}"
        assert min(np.hypot(px - x, py - y) for _, px, py in same) < 0.002, (r, same)
        assert poses.newest(r["robotId"]) - stamp < 1.5, (r, poses.newest(r["robotId"]))


def check_map(page, session) -> None:
    """The page's boxes are the coordinator's (asked like `boxpush map` does), in the title and
    the table, once the map has any (the page started with none)."""
    def page_matches_map():
        bm = query_map(session, "default", 3.0)
        want = sorted(b.box_id for b in bm.boxes) if bm is not None else None
        got = sorted(r["boxId"] for r in rows(page, "boxes"))
        n_robots, n = counts(page.title())
        return bm is not None and n_robots == 3 and n >= 1 and got == want and n == len(want)

    wait_for("the page's boxes are the map's", page_matches_map, 90, every_s=0.5)
    assert {r["state"] for r in rows(page, "boxes")} <= set(m.TRACK_STATES)


def check_goals(page, session) -> None:
    """The scenario's four goals, each in the state the dispatcher answers for it."""
    def page_matches_goals():
        want = {g.goal_id: g.state for g in query_goals(session, "default", 3.0)}
        got = {r["goalId"]: r["state"] for r in rows(page, "goals")}
        return len(want) == 4 and got == want and got

    got = wait_for("the page's goals are the dispatcher's", page_matches_goals, 60, every_s=0.5)
    assert set(got) == {"g-b1", "g-b2", "g-b3", "g-b4"} and set(got.values()) <= set(m.GOAL_STATES)


def check_moving(page) -> None:
    """Robots move (real time): a robot's row changes pose (1 cm, or 1 deg as it turns) while
    we look."""
    def pose(r):
        return np.array([float(r["x"]), float(r["y"]), float(r["theta"])])

    before = {r["robotId"]: pose(r) for r in rows(page, "robots")}

    def moved(r):
        d = pose(r) - before[r["robotId"]]
        return np.hypot(d[0], d[1]) > 0.01 or abs(math.remainder(d[2], math.tau)) > 0.0175

    wait_for("a robot moves on the page", lambda: any(moved(r) for r in rows(page, "robots")), 30)


def check_selection(page, rid: str) -> None:
    """A click on the robot's disc on the canvas selects it: its scan's points (in the map,
    inside the 10 m x 8 m arena) and its camera frame (320 x 240) show."""
    row = page.locator(f"#robots tbody tr[data-robot-id={rid}]")
    cx, cy = float(row.get_attribute("data-canvas-x")), float(row.get_attribute("data-canvas-y"))
    canvas = page.locator("#map").bounding_box()
    page.mouse.click(canvas["x"] + cx, canvas["y"] + cy)
    page.wait_for_function(f"document.querySelector('#selected').dataset.robotId === '{rid}'",
                           timeout=5_000)
    page.wait_for_function("Number(document.querySelector('#scan-info').dataset.points) > 20",
                           timeout=15_000)
    page.wait_for_function("document.querySelector('#camera').complete && "
                           "document.querySelector('#camera').naturalWidth > 0", timeout=15_000)
    assert page.evaluate("document.querySelector('#camera').naturalWidth") == 320
    assert page.evaluate("document.querySelector('#camera').naturalHeight") == 240
    pts = np.array(page.evaluate("view.scan.points"))
    assert len(pts) > 20 and page.evaluate("view.scan.robot_id") == rid
    assert pts[:, 0].min() > -0.2 and pts[:, 0].max() < 10.2, pts
    assert pts[:, 1].min() > -0.2 and pts[:, 1].max() < 8.2, pts


def check_screenshot(page, path: Path) -> None:
    page.screenshot(path=str(path))
    img = cv2.imread(str(path))
    assert img is not None and img.shape[:2] == (820, 1400)
    assert path.stat().st_size > 30_000
    colours = np.unique(img.reshape(-1, 3) // 16, axis=0)
    assert len(colours) > 40 and img.std() > 20, (len(colours), img.std())


def test_the_page_shows_the_fleet_live(fleet_and_view, procs):
    sync_playwright = browser_or_skip()
    endpoint, url, view, start_fleet = fleet_and_view
    t0 = time.monotonic()
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 820})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(url)  # before the fleet: the page is live and shows nothing yet
            page.wait_for_function("document.querySelector('#conn').dataset.state === 'open'",
                                   timeout=10_000)
            page.wait_for_function("document.title === 'boxpush default: 0 robots, 0 boxes'",
                                   timeout=10_000)
            start_fleet()
            with open_session(make_config(connect=[endpoint], env={})) as session:
                poses = Poses(session)
                check_robots(page, poses)
                print(f"3 robots on the page: {time.monotonic() - t0:.1f} s")
                check_map(page, session)
                print(f"the map's boxes on the page: {time.monotonic() - t0:.1f} s "
                      f"({page.title()!r})")
                check_goals(page, session)
                print(f"the goals on the page: {time.monotonic() - t0:.1f} s")
                check_moving(page)
                print(f"a robot moved: {time.monotonic() - t0:.1f} s")
                check_selection(page, "r2")
                print(f"r2's scan and camera: {time.monotonic() - t0:.1f} s")
                check_screenshot(page, procs.log_dir / "view.png")
                assert poses.errors.total == 0
                poses.sub.undeclare()
            assert not errors, errors
        finally:
            browser.close()
    assert view.poll() is None, procs.log("view")  # the view ran throughout
    assert procs.stop(view) == 0, procs.log("view")  # SIGTERM: a clean stop
    print(f"the view stopped: {time.monotonic() - t0:.1f} s")
    log = procs.log("view")
    assert "stopped (0 payloads rejected)" in log and "Traceback" not in log, log
