from __future__ import annotations

import pytest

from protocol import keys


def test_builders_follow_the_design():
    assert keys.clock("default") == "boxpush/default/world/clock"
    assert keys.truth("f1") == "boxpush/f1/world/truth"
    assert keys.teleport("f1") == "boxpush/f1/world/test/teleport"
    assert keys.scan("default", "r1") == "boxpush/default/world/robots/r1/scan"
    assert keys.camera("default", "r1") == "boxpush/default/world/robots/r1/camera"
    assert keys.encoders("default", "r1") == "boxpush/default/world/robots/r1/encoders"
    assert keys.cmd("default", "r2") == "boxpush/default/robots/r2/cmd"
    assert keys.pose("default", "r2") == "boxpush/default/robots/r2/pose"
    assert keys.boxes("default", "r2") == "boxpush/default/robots/r2/boxes"
    assert keys.status("default", "r2") == "boxpush/default/robots/r2/status"
    assert keys.map_("default") == "boxpush/default/map"
    assert keys.map_box("default", "b3") == "boxpush/default/map/boxes/b3"
    assert keys.alive("default", "robot", "r1") == "boxpush/default/alive/robot/r1"
    assert keys.all_robots("default", "boxes") == "boxpush/default/robots/*/boxes"


@pytest.mark.parametrize("bad", ["", "a/b", "*", "**", "r$1", "a?", "a#", "has space", "-x",
                                 "x" * 65, None, 3])
def test_bad_names_rejected(bad):
    with pytest.raises(keys.KeyError_):
        keys.pose("default", bad)
    with pytest.raises(keys.KeyError_):
        keys.clock(bad)


def test_unknown_topics_and_roles_rejected():
    with pytest.raises(keys.KeyError_):
        keys.robot("default", "r1", "nope")
    with pytest.raises(keys.KeyError_):
        keys.alive("default", "nope", "x")
    with pytest.raises(keys.KeyError_):
        keys.stats("default", "router", "x")


@pytest.mark.parametrize(
    "key,parsed",
    [
        (keys.clock("f"), keys.ParsedKey("f", "clock")),
        (keys.truth("f"), keys.ParsedKey("f", "truth")),
        (keys.teleport("f"), keys.ParsedKey("f", "teleport")),
        (keys.scan("f", "r1"), keys.ParsedKey("f", "scan", "r1")),
        (keys.camera("f", "r1"), keys.ParsedKey("f", "camera", "r1")),
        (keys.encoders("f", "r1"), keys.ParsedKey("f", "encoders", "r1")),
        (keys.cmd("f", "r1"), keys.ParsedKey("f", "cmd", "r1")),
        (keys.pose("f", "r1"), keys.ParsedKey("f", "pose", "r1")),
        (keys.boxes("f", "r1"), keys.ParsedKey("f", "boxes", "r1")),
        (keys.status("f", "r1"), keys.ParsedKey("f", "status", "r1")),
        (keys.map_("f"), keys.ParsedKey("f", "map")),
        (keys.map_box("f", "b1"), keys.ParsedKey("f", "map_box", "b1")),
        (keys.alive("f", "robot", "r1"), keys.ParsedKey("f", "alive", "r1", "robot")),
        (keys.stats("f", "coordinator", "c1"), keys.ParsedKey("f", "stats", "c1", "coordinator")),
        (keys.stats("f", "view", "v"), keys.ParsedKey("f", "stats", "v", "view")),
    ],
)
def test_parse_inverts_builders(key, parsed):
    assert keys.parse(key) == parsed


@pytest.mark.parametrize("bad", ["", "/boxpush/default/map", "other/default/map",
                                 "boxpush/default/robots/*/pose", "boxpush/default/what",
                                 "boxpush/default/robots/r1/nope"])
def test_parse_rejects_non_keys(bad):
    with pytest.raises(keys.KeyError_):
        keys.parse(bad)
