"""`boxpush bench fusion --json`: the document a reader relies on, from a short seeded run."""

from __future__ import annotations

import json
import subprocess
import sys

from support import REPO, child_env


def test_bench_fusion_json_reports_both_targets():
    out = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "bench", "fusion", "--trials", "20",
         "--json"], cwd=REPO, env=child_env(), capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    methods = res["methods"]
    assert set(methods) == {"split-ci", "ci", "independent"}
    for m in methods.values():
        lo, hi = m["nees_band"]
        assert 0 < lo < 3 < hi and m["boxes_scored"] > 0 and m["median_us_per_message"] > 0
    b = res["best_single_robot"]
    assert b["ratio_fused_to_best_single"] == b["fused_rmse_same_boxes_m"] / b["rmse_m"]
    assert res["targets"]["fused_rmse_below_best_single"] is (b["ratio_fused_to_best_single"] < 1)
    assert b["ratio_fused_to_best_single"] < 1.0  # fusing robots beats the best of them
    # Counting shared robot errors as independent is what makes a map overconfident.
    assert methods["independent"]["mean_nees"] > 2 * methods["split-ci"]["mean_nees"]
    assert methods["ci"]["mean_nees"] < methods["split-ci"]["mean_nees"]
    assert res["config"]["trials"] == 20 and res["config"]["messages"] > 0
