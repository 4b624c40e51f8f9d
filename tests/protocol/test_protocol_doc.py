"""docs/protocol.md agrees with the code, and its plain-zenoh example works."""

from __future__ import annotations

import re
import sys

import pytest

from protocol import doc, keys
from protocol import messages as m
from support import REPO

DOC = REPO / "docs" / "protocol.md"


def test_every_schema_is_documented():
    text = DOC.read_text()
    for cls in m.MESSAGE_TYPES:
        assert f"`{cls.SCHEMA}`" in text, f"{cls.SCHEMA} missing from docs/protocol.md"


def test_field_tables_match_the_code():
    text = DOC.read_text()
    assert doc.splice(text) == text, "docs/protocol.md is stale: run python -m protocol.doc --write"


def test_every_key_kind_is_documented():
    text = DOC.read_text()
    for k in [keys.clock("F"), keys.truth("F"), keys.teleport("F"), keys.encoders("F", "I"), keys.scan("F", "I"),
              keys.camera("F", "I"), keys.cmd("F", "I"), keys.pose("F", "I"),
              keys.boxes("F", "I"), keys.status("F", "I"), keys.robot("F", "I", "task"),
              keys.map_("F"), keys.map_box("F", "B"), keys.goal("F", "G"),
              keys.goal_status("F", "G"), keys.task("F", "I")]:
        pattern = (k.replace("/F/", "/<fleet>/").replace("/I/", "/<id>/").replace("/B", "/<box>")
                   .replace("/G", "/<goal>"))
        pattern = pattern[:-2] + "/<id>" if pattern.endswith("/I") else pattern
        assert f"`{pattern}`" in text, pattern


def test_the_stats_key_and_its_roles_are_documented():
    text = DOC.read_text()
    assert "`boxpush/<fleet>/stats/<role>/<id>`" in text
    for role in keys.STATS_ROLES:
        assert keys.parse(keys.stats("F", role, "I")).kind == "stats"
        assert f"`{role}`" in text.split("### Statistics", 1)[1].split("###", 1)[0], role


def _example() -> str:
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)
    [example] = [b for b in blocks if "import zenoh" in b]
    assert "protocol" not in example and "boxpush" not in example.split("subscriber(")[0]
    return example


@pytest.mark.integration
def test_plain_zenoh_example_decodes_a_pose(procs, router, tmp_path):
    script = tmp_path / "example.py"
    script.write_text(_example())
    ex = procs.start("example", [sys.executable, str(script), router, "2"])
    procs.start("pub", [sys.executable, str(REPO / "tests" / "peer.py"), "pub", router,
                        keys.pose("default", "r1"), "100"])
    assert ex.wait(30) == 0, procs.log("example")
    lines = [x for x in procs.log("example").splitlines() if x.startswith("r1 ")]
    assert len(lines) == 2, procs.log("example")
    assert "y=2.000 m theta=0.500 rad sigma_xy=(0.100, 0.200) m" in lines[0]
