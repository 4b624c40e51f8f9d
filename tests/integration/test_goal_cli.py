"""`boxpush goal put|list|cancel` against a real router: a subscriber receives the Goal the
command puts, `list` shows what a goals/*/status queryable answers."""

from __future__ import annotations

import json
import math
import queue
import subprocess
import sys

import pytest

from protocol import codec, keys
from protocol import messages as m
from protocol.session import make_config, open_session
from support import REPO, child_env

pytestmark = pytest.mark.integration


def boxpush(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "fleet.cli", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=REPO, env=child_env())


def session(router):
    return open_session(make_config(connect=[router], env={}))


_TOKENS: list = []


def received(s, key, fleet="default"):
    """A queue of (key, payload) for every sample on ``key``, and its subscriber, with the
    liveliness token of a coordinator (a goal is put only while one is alive)."""
    q: queue.Queue = queue.Queue()
    sub = s.declare_subscriber(key, lambda x: q.put((str(x.key_expr), x.payload.to_bytes())))
    token = s.liveliness().declare_token(keys.alive(fleet, "coordinator", "coordinator"))
    _TOKENS.append(token)  # held until the session closes
    return q, sub


def test_put_reaches_a_subscriber_as_a_valid_goal(router):
    with session(router) as s:
        got, sub = received(s, keys.all_goals("default"))
        res = boxpush("goal", "put", "g1", "--near", "3", "2", "--pose", "5.5", "2",
                      "--heading-deg", "270", "--tolerance-m", "0.1", "--connect", router)
        key, payload = got.get(timeout=20)
        res2 = boxpush("goal", "put", "g2", "--box", "t3", "--pose", "7", "4.5",
                       "--connect", router)
        key2, payload2 = got.get(timeout=20)
        sub.undeclare()
    assert res.returncode == 0, res.stderr
    assert "goal g1" in res.stdout and "boxpush/default/goals/g1" in res.stdout
    assert key == keys.goal("default", "g1")
    g = codec.decode(payload, m.Goal)
    assert (g.goal_id, g.box_id, g.near, g.near_radius_m) == ("g1", "", (3.0, 2.0), 0.5)
    assert (g.pose.x, g.pose.y) == (5.5, 2.0)
    assert g.pose.theta == pytest.approx(-math.pi / 2)  # 270 deg, wrapped
    assert (g.tolerance_m, g.tolerance_deg, g.cancel, g.source) == (0.1, 5.0, False, "goal-cli")
    assert res2.returncode == 0, res2.stderr
    g2 = codec.decode(payload2, m.Goal)
    assert key2 == keys.goal("default", "g2")
    assert (g2.box_id, g2.near, g2.pose.theta, g2.tolerance_m) == ("t3", (), 0.0, 0.05)
    assert g2.seq > g.seq  # a later command's goal has the larger seq


def test_cancel_puts_a_goal_with_cancel_set(router):
    with session(router) as s:
        got, sub = received(s, keys.goal("other", "g1"), "other")
        res = boxpush("goal", "cancel", "g1", "--fleet", "other", "--connect", router)
        key, payload = got.get(timeout=20)
        sub.undeclare()
    assert res.returncode == 0, res.stderr
    g = codec.decode(payload, m.Goal)
    assert (key, g.goal_id, g.cancel) == ("boxpush/other/goals/g1", "g1", True)
    assert "cancel goal g1" in res.stdout


def test_put_with_nobody_listening_says_so(router):
    res = boxpush("goal", "put", "g1", "--box", "t1", "--pose", "1", "1", "--timeout", "0.5",
                  "--connect", router)
    assert res.returncode == 1
    assert "no coordinator was alive and subscribed to boxpush/default/goals/g1" in res.stderr
    assert "Traceback" not in res.stderr


def test_a_reader_of_every_key_is_not_the_dispatcher(router):
    """A recorder or a watch on boxpush/<fleet>/** matches goals/<id> too: a goal put while only
    such a reader listens (no coordinator alive) says so, as it would be lost."""
    with session(router) as s:
        got, sub = queue.Queue(), s.declare_subscriber(
            keys.everything("default"), lambda x: got.put(str(x.key_expr)))
        res = boxpush("goal", "put", "g1", "--box", "t1", "--pose", "1", "1", "--timeout", "1",
                      "--connect", router)
        sub.undeclare()
    assert res.returncode == 1, res.stdout
    assert "no coordinator was alive" in res.stderr


def status(gid, state, **kw):
    return m.GoalStatus(stamp=kw.pop("stamp", 5.0), seq=kw.pop("seq", 1), source="coordinator",
                        goal_id=gid, state=state, pose=m.Pose2D(x=5.5, y=2.0, theta=0.0), **kw)


def test_list_shows_every_goal_the_dispatcher_answers(router):
    answers = [
        status("g2", "failed", reason="no box near (9, 9)"),
        status("g1", "pushing", box_id="t3", robots=("r1", "r2"), needs_robots=2,
               error_m=0.412, heading_error_deg=12.0),
        status("g1", "assigned", box_id="t3", robots=("r1",), stamp=4.0),  # older: left out
    ]

    def on_query(q):
        for st in answers:
            q.reply(keys.goal_status("default", st.goal_id), codec.encode(st))
        q.reply(keys.goal_status("default", "junk"), b"not msgpack")
        q.reply(keys.goal_status("default", "g9"), codec.encode(answers[0]))  # wrong id
        q.drop()

    with session(router) as s:
        qa = s.declare_queryable(keys.all_goal_status("default"), on_query)
        res = boxpush("goal", "list", "--json", "--connect", router)
        table = boxpush("goal", "list", "--connect", router)
        qa.undeclare()
    assert res.returncode == 0, res.stderr
    got = json.loads(res.stdout)
    assert [g["goal_id"] for g in got] == ["g1", "g2"]
    assert got[0]["schema"] == "boxpush.GoalStatus"
    assert (got[0]["state"], got[0]["robots"], got[0]["error_m"]) == ("pushing", ["r1", "r2"], 0.412)
    assert got[1]["reason"] == "no box near (9, 9)"
    assert "rejected reply on boxpush/default/goals/junk/status" in res.stderr
    assert "rejected reply on boxpush/default/goals/g9/status: it carries goal 'g2'" in res.stderr
    assert table.returncode == 0, table.stderr
    lines = table.stdout.splitlines()
    assert lines[0].split()[:4] == ["goal", "state", "box", "robots"]
    assert lines[1].split() == ["g1", "pushing", "t3", "r1,r2", "0.412", "12.0", "-"]
    assert lines[2].split()[:3] == ["g2", "failed", "-"] and lines[2].endswith("no box near (9, 9)")


def test_list_with_no_goals(router):
    res = boxpush("goal", "list", "--timeout", "0.5", "--connect", router)
    assert res.returncode == 1 and "no coordinator is alive" in res.stderr
    assert "Traceback" not in res.stderr
    with session(router) as s:
        token = s.liveliness().declare_token(keys.alive("default", "coordinator", "c1"))
        res = boxpush("goal", "list", "--timeout", "0.5", "--connect", router)
        js = boxpush("goal", "list", "--json", "--timeout", "0.5", "--connect", router)
        token.undeclare()
    assert res.returncode == 0, res.stderr
    assert "no goals (coordinator c1 is alive)" in res.stdout
    assert js.returncode == 0 and json.loads(js.stdout) == []
