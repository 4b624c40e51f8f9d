"""fleet/contacts.py: closed-form geometry, and contacts counted once per touch with a gap
hysteresis."""

from __future__ import annotations

import math

import pytest

from fleet import contacts
from fleet.contacts import ContactCounter, Obstacles
from protocol import messages as m
from world_sim import scenario

# A 10 x 8 arena, a 1 x 1 pillar at (5..6, 5..6), two robots of radius 0.2 (r2: 0.3) and a
# 1.0 x 0.5 box.
WORLD = scenario.loads("""
[[obstacles]]
points = [[5.0, 5.0], [6.0, 5.0], [6.0, 6.0], [5.0, 6.0]]

[[obstacles]]
points = [[8.0, 1.0], [8.0, 3.0]]

[[boxes]]
id = "b1"
pose = [3.0, 2.0, 0.0]

[[robots]]
id = "r1"
pose = [1.0, 1.0, 0.0]
[[robots]]
id = "r2"
pose = [2.0, 1.0, 0.0]
radius_m = 0.3
""")
W = contacts.WALL_RADIUS_M
BOX = (3.0, 2.0, 0.0)


def test_wall_radius_is_the_worlds():
    from world_sim.world import WALL_RADIUS_M
    assert contacts.WALL_RADIUS_M == WALL_RADIUS_M


def test_point_and_segment_distances():
    assert contacts.point_segment_distance((0.0, 1.0), (-1.0, 0.0), (1.0, 0.0)) == 1.0
    assert contacts.point_segment_distance((4.0, 4.0), (0.0, 0.0), (1.0, 0.0)) == 5.0  # the end
    assert contacts.point_segment_distance((1.0, 1.0), (2.0, 2.0), (2.0, 2.0)) == pytest.approx(
        math.sqrt(2))
    assert contacts.segment_distance((0, 0), (2, 2), (0, 2), (2, 0)) == 0.0  # crossing
    assert contacts.segment_distance((0, 0), (1, 0), (1, 0), (1, 1)) == 0.0  # sharing an end
    assert contacts.segment_distance((0, 0), (1, 0), (0, 0.5), (1, 0.5)) == 0.5  # parallel
    assert contacts.segment_distance((0, 0), (1, 0), (2, -1), (2, 1)) == 1.0  # a T apart


def test_box_footprint_distances():
    # a 1.0 x 0.5 box turned by 90 deg: it spans x 2.75..3.25, y 1.5..2.5
    pose = (3.0, 2.0, math.pi / 2)
    assert contacts.point_rect_distance((3.0, 2.0), pose, 1.0, 0.5) == 0.0
    assert contacts.point_rect_distance((4.25, 2.0), pose, 1.0, 0.5) == pytest.approx(1.0)
    assert contacts.point_rect_distance((3.0, 3.5), pose, 1.0, 0.5) == pytest.approx(1.0)
    assert contacts.point_rect_distance((4.25, 3.5), pose, 1.0, 0.5) == pytest.approx(math.sqrt(2))
    # two boxes side by side, 0.3 apart; one turned by 45 deg, its corner 0.3 from the other
    assert contacts.rect_distance((0, 0, 0), (1.0, 0.5), (1.3, 0, 0), (0.3, 0.3)) == \
        pytest.approx(1.3 - 0.5 - 0.15)
    half_diag = math.hypot(0.5, 0.5)
    assert contacts.rect_distance((0, 0, 0), (1.0, 1.0), (0.5 + 0.3 + half_diag, 0, math.pi / 4),
                                  (1.0, 1.0)) == pytest.approx(0.3)
    # one inside the other overlaps
    assert contacts.rect_distance((0, 0, 0), (2.0, 2.0), (0, 0, 0.3), (0.5, 0.5)) == 0.0


def test_obstacle_gaps_of_a_disc_and_a_box():
    obs = Obstacles.of(WORLD)
    assert [name for name, *_ in obs.groups] == ["wall", "obstacle[0]", "obstacle[1]"]
    g = obs.disc_gaps((1.0, 0.5), 0.2)  # 0.5 from the y = 0 wall
    assert g["wall"] == pytest.approx(0.5 - 0.2 - W)
    assert g["obstacle[0]"] == pytest.approx(math.hypot(4.0, 4.5) - 0.2 - W)
    assert obs.disc_gaps((5.5, 5.5), 0.2)["obstacle[0]"] == -0.2  # inside the pillar
    assert obs.disc_gaps((7.5, 2.0), 0.2)["obstacle[1]"] == pytest.approx(0.5 - 0.2 - W)
    # a box turned by 45 deg whose corner is 0.3 from the pillar's left side
    half_diag = math.hypot(0.5, 0.25)
    corner_dx = math.cos(math.pi / 4 - math.atan2(0.25, 0.5)) * half_diag
    bx = 5.0 - 0.3 - corner_dx
    assert obs.box_gaps((bx, 5.5, math.pi / 4), 1.0, 0.5)["obstacle[0]"] == pytest.approx(0.3 - W)
    assert obs.box_gaps((5.5, 5.5, 0.0), 1.0, 0.5)["obstacle[0]"] == -W  # overlapping
    assert obs.box_gaps((8.0, 2.0, 0.0), 1.0, 0.5)["obstacle[1]"] == -W  # the segment crosses it


def robots(x1, x2, y=4.0):
    return {"r1": (x1, y, 0.0), "r2": (x2, y, 0.0)}


def test_robots_touching_count_once_per_touch():
    c = ContactCounter(WORLD, touch_m=0.005, release_m=0.02)
    gap = 0.2 + 0.3  # radii
    steps = [1.0, 0.2, 0.01, 0.004, 0.0, -0.01, 0.004, 0.015, 0.005, 0.019,  # one touch
             0.021, 0.1,                                                     # apart
             0.003, 0.003,                                                   # a second touch
             ]
    onsets = [len(c.update_poses(robots(2.0, 2.0 + gap + s), {"b1": BOX}, stamp=i * 0.01))
              for i, s in enumerate(steps)]
    assert onsets == [0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0]
    assert c.counts == {"robot_robot": 2, "robot_wall": 0, "box_obstacle": 0}
    assert [(e.kind, e.a, e.b, e.stamp) for e in c.events] == [
        ("robot_robot", "r1", "r2", 0.03), ("robot_robot", "r1", "r2", 0.12)]
    assert c.by_body() == {"r1": {"robot_robot": 2}, "r2": {"robot_robot": 2}}


def test_without_hysteresis_jitter_would_count_every_time():
    c = ContactCounter(WORLD, touch_m=0.005, release_m=0.02)
    for s in [0.004, 0.006, 0.004, 0.006, 0.004]:  # jitter across the touch threshold
        c.update_poses(robots(2.0, 2.5 + s))
    assert c.counts["robot_robot"] == 1


def test_a_robot_on_a_wall_and_on_an_obstacle():
    c = ContactCounter(WORLD)
    c.update_poses({"r1": (1.0, 0.2 + W + 0.003, 0.0)})  # on the y = 0 wall
    c.update_poses({"r1": (0.2 + W, 0.2 + W, 0.0)})      # into the corner: still one touch
    assert c.counts["robot_wall"] == 1
    assert c.touching == {("robot_wall", "r1", "wall")}
    c.update_poses({"r1": (1.0, 1.0, 0.0)})              # away
    c.update_poses({"r1": (5.0 - 0.2 - W, 5.5, 0.0)})    # on the pillar
    c.update_poses({"r2": (8.0 + 0.3 + W, 2.0, 0.0), "r1": (1.0, 1.0, 0.0)})  # r2 on the segment
    assert c.counts["robot_wall"] == 3
    assert [(e.a, e.b) for e in c.events] == [("r1", "wall"), ("r1", "obstacle[0]"),
                                             ("r2", "obstacle[1]")]


def test_a_box_pushed_into_the_pillar_and_a_wall():
    c = ContactCounter(WORLD)
    for x in (3.0, 3.5, 4.0, 4.5 - W):  # the box's +x face reaches the pillar's left side
        c.update_poses({}, {"b1": (x, 5.5, 0.0)})
    assert c.counts == {"robot_robot": 0, "robot_wall": 0, "box_obstacle": 1}
    c.update_poses({}, {"b1": (0.5 + W, 5.5, 0.0)})  # its -x face on the x = 0 wall
    assert c.counts["box_obstacle"] == 2
    assert c.touching == {("box_obstacle", "b1", "wall")}


def test_a_robot_touching_a_box_is_not_counted():
    c = ContactCounter(WORLD)
    c.update_poses({"r1": (3.0 - 0.5 - 0.2, 2.0, 0.0)}, {"b1": BOX})
    assert sum(c.counts.values()) == 0


def test_truth_samples_step_the_counter_with_their_own_sizes():
    def truth(t, x2):
        return m.Truth(stamp=t, seq=0, source="world", robots=[
            m.TruthRobot(robot_id="r1", pose=m.Pose2D(x=2.0, y=4.0, theta=0.0), radius_m=0.2),
            m.TruthRobot(robot_id="r2", pose=m.Pose2D(x=x2, y=4.0, theta=0.0), radius_m=0.3)],
            boxes=[m.TruthBox(box_id="b1", pose=m.Pose2D(x=9.5 - W, y=4.0, theta=0.0),
                              length_m=1.0, width_m=0.5)])
    c = ContactCounter(WORLD)
    assert [(e.kind, e.a, e.b) for e in c.update(truth(0.02, 3.0))] == [
        ("box_obstacle", "b1", "wall")]
    assert [(e.kind, e.stamp) for e in c.update(truth(0.04, 2.5))] == [("robot_robot", 0.04)]
    assert c.summary() == {"robot_robot": 1, "robot_wall": 0, "box_obstacle": 1}


def test_bad_use_is_refused():
    with pytest.raises(ValueError, match="release_m"):
        ContactCounter(WORLD, touch_m=0.02, release_m=0.01)
    with pytest.raises(KeyError, match="r9"):
        ContactCounter(WORLD).update_poses({"r9": (1.0, 1.0, 0.0)})


def test_the_cutoff_changes_no_gap_near_contact():
    import random
    obs = Obstacles.of(WORLD)
    rng = random.Random(3)
    for _ in range(300):
        x, y, t = rng.uniform(0.5, 9.5), rng.uniform(0.5, 7.5), rng.uniform(-3, 3)
        for exact, fast in ((obs.disc_gaps((x, y), 0.2), obs.disc_gaps((x, y), 0.2, cutoff=0.05)),
                            (obs.box_gaps((x, y, t), 1.0, 0.5),
                             obs.box_gaps((x, y, t), 1.0, 0.5, cutoff=0.05))):
            for name, gap in exact.items():
                if gap <= 0.05:
                    assert fast[name] == pytest.approx(gap), (x, y, t, name)
                else:
                    assert 0.05 < fast[name] <= gap + 1e-12, (x, y, t, name)


def test_a_world_steps_the_counter():
    from world_sim.world import World
    world = World(WORLD)
    c = ContactCounter(WORLD)
    for _ in range(5):
        world.step()
        assert c.update_world(world) == []
    world.teleport("r1", (0.2 + W + 0.002, 4.0, 0.0))  # free, but on the x = 0 wall
    world.step()
    assert [(e.kind, e.a, e.b) for e in c.update_world(world)] == [("robot_wall", "r1", "wall")]
    assert c.events[0].stamp == pytest.approx(world.time)
