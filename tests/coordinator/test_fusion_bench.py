"""`boxpush bench fusion --json`: the document a reader relies on, from short seeded runs of both
cases, and the localised robots' split in the synthetic messages."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from bench.synthetic import SyntheticConfig, generate, without_shared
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


def test_bench_fusion_localised_case_compares_the_split_with_all_shared_and_independent():
    out = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "bench", "fusion", "--case", "localised",
         "--trials", "12", "--json"], cwd=REPO, env=child_env(), capture_output=True, text=True,
        timeout=120)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res["config"]["case"] == "localised"
    methods = res["methods"]
    assert set(methods) == {"split-ci", "all-shared", "ci", "independent"}
    nees = {k: m["mean_nees"] for k, m in methods.items()}
    # Told the split, the coordinator sits between taking every pose error as shared (today's
    # treatment of a robot that does not say) and taking none as shared (overconfident).
    assert nees["all-shared"] < 0.7 * nees["split-ci"] < nees["split-ci"] < nees["independent"]
    assert methods["split-ci"]["rmse_m"] < methods["all-shared"]["rmse_m"]
    assert "fused_rmse_at_most_0.7_best_single" in res["targets"]
    assert res["best_single_robot"]["ratio_fused_to_best_single"] < 1.0


def test_localised_robots_give_the_split_and_old_ones_do_not():
    scn = generate(SyntheticConfig(localised=True, duration_s=40.0), np.random.default_rng(3))
    obs = [o for b in scn.batches for o in b.observations]
    assert obs and all(o.shared is not None for o in obs)
    assert all(np.linalg.eigvalsh(o.pose.covariance - o.shared).min() > 0 for o in obs)
    assert all(o.shared is None for b in without_shared(scn.batches) for o in b.observations)
    old = generate(SyntheticConfig(duration_s=40.0), np.random.default_rng(3))
    assert all(o.shared is None for b in old.batches for o in b.observations)
