"""`boxpush bench fusion --fleet` in its quickest form: 30 sim s of the default scenario, the
JSON document it writes and the table it prints. A track is confirmed at its first observation
here (``--confirm-hits 1``) so that each robot's own map holds boxes this early."""

from __future__ import annotations

import json
import math
import subprocess
import sys

from support import REPO, child_env
from world_sim.scenario import DEFAULT_SCENARIO, load


def test_bench_fusion_fleet_writes_the_fused_map_against_each_robot(tmp_path):
    path = tmp_path / "fleet.json"
    out = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "bench", "fusion", "--fleet", "default.toml",
         "--duration", "30", "--confirm-hits", "1", "--json", str(path)],
        cwd=REPO, env=child_env(), capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stderr[-3000:]
    res = json.loads(path.read_text())
    sc = load(DEFAULT_SCENARIO)
    c = res["config"]
    assert c["mode"] == "fleet" and c["scenario"] == "default" and c["confirm_hits"] == 1
    assert c["reached_s"] >= 30.0 - 1e-9 and c["robots"] == list(sc.robot_ids)
    assert c["messages"] > 0 and c["observations"] >= c["messages"]

    fused = res["fused"]
    assert 0 < fused["rmse_m"] < 0.05 and math.isfinite(fused["mean_nees"])
    lo, hi = fused["nees_band"]
    assert 0 < lo < 3 < hi and fused["boxes_scored"] >= 1
    assert fused["nees_inside_band"] is (lo <= fused["mean_nees"] <= hi)
    assert 0 < res["all_shared"]["rmse_m"] < 0.05
    assert res["live"]["same_as_replay"] is True  # the replay is the closed loop's own map

    scored = {x["truth_id"] for x in res["boxes"] if x["fused"] is not None}
    assert [x["truth_id"] for x in res["boxes"]] == list(sc.box_ids)
    assert len(scored) == fused["boxes_scored"]
    robots = res["robots"]
    assert set(robots) == set(c["robots"])
    assert sum(d["messages"] for d in robots.values()) == c["messages"]
    for d in robots.values():
        assert set(d["common_boxes"]) <= scored
        assert d["common"]["boxes_scored"] == len(d["common_boxes"])

    b = res["best_single_robot"]
    assert b["robot_id"] in robots and set(b["boxes"]) <= scored and b["boxes_scored"] >= 1
    assert math.isfinite(b["ratio_fused_to_best_single"]) and b["ratio_fused_to_best_single"] > 0
    assert b["ratio_fused_to_best_single"] == b["fused_rmse_same_boxes_m"] / b["rmse_m"]
    assert b["rmse_m"] == min(d["common"]["rmse_m"] for d in robots.values()
                              if d["common"]["boxes_scored"])
    assert math.isfinite(b["all_shared"]["ratio_to_best_single"])
    t = res["targets"]
    assert t["fused_rmse_at_most_0.7_best_single"] is (b["ratio_fused_to_best_single"] <= 0.7)
    assert t["fused_nees_inside_band"] is fused["nees_inside_band"]

    text = out.stdout
    assert "best single robot" in text and "targets:" in text
    assert all(f"\n{r} " in text for r in robots)
