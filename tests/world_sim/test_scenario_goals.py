"""Scenario goals: `[[goals]]` entries load into frozen records, every bad value is refused with
its field named, goal_message names the box by where it starts, and the shipped goal scenarios
are feasible (each target free of walls, obstacles and every other box)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from fleet.contacts import Obstacles, box_corners, point_rect_distance
from protocol import codec
from protocol import messages as m
from world_sim import scenario
from world_sim.scenario import SCENARIO_DIR, GoalConfig, ScenarioError

WORLD = """
[[robots]]
id = "r1"
pose = [1.0, 1.0, 0.0]

[[boxes]]
id = "b1"
pose = [3.0, 2.0, 0.0]

[[boxes]]
id = "b2"
pose = [6.0, 5.0, 1.0]
"""


def goal(**keys) -> str:
    body = {"box": '"b1"', "pose": "[5.0, 2.0, 0.5]", **keys}
    return "\n[[goals]]\n" + "".join(f"{k} = {v}\n" for k, v in body.items() if v is not None)


def test_goals_load_with_their_defaults():
    sc = scenario.loads(WORLD + goal() + goal(box='"b2"', pose="[6.0, 2.5, -1.0]", id='"park"',
                                              tolerance_m="0.1", tolerance_deg="10"))
    g1, g2 = sc.goals
    assert (g1.goal_id, g1.box_id, g1.pose) == ("g-b1", "b1", (5.0, 2.0, 0.5))
    assert (g1.tolerance_m, g1.tolerance_deg) == (0.05, 5.0)
    assert (g2.goal_id, g2.box_id, g2.tolerance_m, g2.tolerance_deg) == ("park", "b2", 0.1, 10.0)
    assert sc.goal_ids == ("g-b1", "park") and sc.goal("park") is g2
    with pytest.raises(dataclasses.FrozenInstanceError):
        g1.pose = (0.0, 0.0, 0.0)
    with pytest.raises(KeyError, match="no goal 'nope'"):
        sc.goal("nope")


def test_a_scenario_without_goals_has_none():
    assert scenario.loads(WORLD).goals == ()
    assert scenario.load(scenario.DEFAULT_SCENARIO).goals == ()


def test_a_goal_record_built_in_code_takes_the_default_id():
    assert GoalConfig(box_id="b7", pose=(1, 2, 0)).goal_id == "g-b7"
    assert GoalConfig(goal_id="x", box_id="b7", pose=(1, 2, 0)).goal_id == "x"


@pytest.mark.parametrize("text, field, why", [
    (goal(box='"b9"'), "goals[0].box", "no box 'b9' in the scenario; boxes: b1, b2"),
    (goal() + goal(pose="[6.0, 2.0, 0.0]"), "goals[1].box", "already has a goal (goals[0])"),
    (goal(id='"g"') + goal(box='"b2"', id='"g"'), "goals[1].id", "duplicate id 'g'"),
    (goal(pose="[5.0, 2.0]"), "goals[0].pose", "3 finite numbers"),
    (goal(pose="[5.0, 2.0, nan]"), "goals[0].pose", "3 finite numbers"),
    (goal(pose="[5.0, 'x', 0.0]"), "goals[0].pose[1]", "expected a number"),
    (goal(pose="[50.0, 2.0, 0.0]"), "goals[0].pose", "outside the arena"),
    (goal(pose="[9.7, 2.0, 0.0]"), "goals[0].pose", "outside the arena"),   # a corner pokes out
    (goal(pose="[9.7, 2.0, 1.5708]"), None, None),                          # turned, it fits
    (goal(pose=None), "goals[0].pose", "missing"),
    (goal(box=None), "goals[0].box", "missing"),
    (goal(tolerance_m="0.0"), "goals[0].tolerance_m", "> 0.0"),
    (goal(tolerance_m="-0.1"), "goals[0].tolerance_m", "> 0.0"),
    (goal(tolerance_deg="0"), "goals[0].tolerance_deg", "> 0.0"),
    (goal(tolerance_deg="200.0"), "goals[0].tolerance_deg", "<= 180.0"),
    (goal(id='"g/1"'), "goals[0].id", "invalid name"),
    (goal(id='"a b"'), "goals[0].id", "invalid"),
    (goal(id="3"), "goals[0].id", "expected a string"),
    (goal(speed="1.0"), "goals[0].speed", "unknown key"),
])
def test_bad_goals_name_the_field(text, field, why):
    if field is None:
        assert len(scenario.loads(WORLD + text).goals) == 1
        return
    with pytest.raises(ScenarioError) as e:
        scenario.loads(WORLD + text, "test.toml")
    assert e.value.field == field, str(e.value)
    assert why in str(e.value) and str(e.value).startswith("test.toml: " + field)


def test_goals_must_be_a_list_of_tables():
    with pytest.raises(ScenarioError, match="goals: expected a list"):
        scenario.loads("goals = 3\n" + WORLD)


def test_goal_message_names_the_box_by_its_start():
    sc = scenario.loads(WORLD + goal(box='"b2"', pose="[3.0, 6.0, 4.0]", tolerance_m="0.2"))
    msg = scenario.goal_message(sc.goals[0], sc, stamp=1.5, seq=7, source="launcher")
    assert isinstance(msg, m.Goal)
    assert (msg.goal_id, msg.box_id, msg.near, msg.near_radius_m) == ("g-b2", "", (6.0, 5.0), 0.5)
    assert (msg.pose.x, msg.pose.y) == (3.0, 6.0)
    assert msg.pose.theta == pytest.approx(4.0 - 2 * math.pi)  # wrapped to (-pi, pi]
    assert (msg.tolerance_m, msg.tolerance_deg, msg.cancel) == (0.2, 5.0, False)
    assert (msg.stamp, msg.seq, msg.source) == (1.5, 7, "launcher")
    assert codec.decode(codec.encode(msg), m.Goal) == msg


def test_goal_messages_for_a_whole_scenario():
    sc = scenario.load(SCENARIO_DIR / "push.toml")
    msgs = scenario.goal_messages(sc, stamp=2.0, source="fleet", first_seq=10)
    assert [g.goal_id for g in msgs] == list(sc.goal_ids) == ["g-b1", "g-b2", "g-b3", "g-b4"]
    assert [g.seq for g in msgs] == [10, 11, 12, 13]
    assert [g.near for g in msgs] == [sc.box(g.box_id).pose[:2] for g in sc.goals]
    assert msgs[3].tolerance_m == 0.1 and msgs[3].tolerance_deg == 10.0


# --- the shipped goal scenarios --------------------------------------------------------------

GOAL_SCENARIOS = ("push.toml", "heavy.toml", "dense_push.toml")


def _free_margin(sc, g) -> tuple[float, str]:
    """How far the target centre is from the nearest wall, obstacle or other box (at its start
    and at its own target), and which it is."""
    obstacles = Obstacles.of(sc)
    gaps = {name: gap for name, gap in obstacles.disc_gaps(g.pose[:2], 0.0).items()}
    targets = {h.box_id: h.pose for h in sc.goals}
    for b in sc.boxes:
        if b.box_id == g.box_id:
            continue
        gaps[f"{b.box_id} at its start"] = point_rect_distance(g.pose[:2], b.pose, b.length_m,
                                                               b.width_m)
        if b.box_id in targets:
            gaps[f"{b.box_id} at its target"] = point_rect_distance(
                g.pose[:2], targets[b.box_id], b.length_m, b.width_m)
    name = min(gaps, key=gaps.get)
    return gaps[name], name


@pytest.mark.parametrize("name", GOAL_SCENARIOS)
def test_every_shipped_goal_target_is_free(name):
    sc = scenario.load(SCENARIO_DIR / name)
    assert sc.goals and sc.name == name.removesuffix(".toml")
    a = sc.arena
    for g in sc.goals:
        b = sc.box(g.box_id)
        for x, y in box_corners(g.pose, b.length_m, b.width_m):
            assert a.origin[0] < x < a.origin[0] + a.width_m, (g.goal_id, x)
            assert a.origin[1] < y < a.origin[1] + a.depth_m, (g.goal_id, y)
        need = math.hypot(b.length_m, b.width_m) / 2 + 0.1
        margin, what = _free_margin(sc, g)
        assert margin >= need, f"{name}: {g.goal_id} is {margin:.2f} m from {what}, needs {need:.2f}"


def test_push_has_a_goal_2_to_4_m_away_for_every_default_box():
    sc = scenario.load(SCENARIO_DIR / "push.toml")
    default = scenario.load(scenario.DEFAULT_SCENARIO)
    assert sc.box_ids == default.box_ids and sc.robot_ids == default.robot_ids
    assert {g.box_id for g in sc.goals} == set(sc.box_ids)
    turns = []
    for g in sc.goals:
        start = sc.box(g.box_id).pose
        assert 2.0 <= math.hypot(g.pose[0] - start[0], g.pose[1] - start[1]) <= 4.0
        turn = abs(math.degrees(math.remainder(g.pose[2] - start[2], 2 * math.pi)))
        assert turn <= 90.0 + 1e-3
        turns.append(turn)
    assert max(turns) > 30.0  # some goals turn their box


def test_heavy_has_a_box_one_robot_cannot_slide_and_a_light_one():
    sc = scenario.load(SCENARIO_DIR / "heavy.toml")
    push_n = {r.traction * r.mass_kg * scenario.GRAVITY_M_S2 for r in sc.robots}
    assert len(push_n) == 1
    (push_n,) = push_n
    need = {b.box_id: math.ceil(b.floor_friction * b.mass_kg * scenario.GRAVITY_M_S2 / push_n)
            for b in sc.boxes}
    assert sorted(need.values()) == [1, 2]
    assert {g.box_id for g in sc.goals} == set(sc.box_ids)
    assert len(sc.robots) >= 3  # a team of two and one more


def test_dense_push_is_the_dense_world_with_ten_goals():
    sc = scenario.load(SCENARIO_DIR / "dense_push.toml")
    dense = scenario.load(scenario.DENSE_SCENARIO)
    assert len(sc.goals) == 10 and {g.box_id for g in sc.goals} == set(dense.box_ids)
    assert [b.pose for b in sc.boxes] == [b.pose for b in dense.boxes]
    assert [r.start_pose for r in sc.robots] == [r.start_pose for r in dense.robots]
    assert [o.points for o in sc.obstacles] == [o.points for o in dense.obstacles]


def test_the_free_check_sees_a_target_on_an_obstacle_or_a_box():
    sc = scenario.load(SCENARIO_DIR / "dense_push.toml")
    on_pillar = dataclasses.replace(sc.goals[0], pose=(7.0, 5.0, 0.0))
    margin, what = _free_margin(sc, on_pillar)
    assert margin < 0.1 and what == "obstacle[0]"
    b02 = sc.box("b02").pose
    beside_b02 = dataclasses.replace(sc.goals[0], pose=(b02[0], b02[1] + 0.6, 0.0))
    margin, what = _free_margin(sc, beside_b02)
    assert margin < 0.66 and what == "b02 at its start"
