"""``python -m world_sim`` and ``python -m coordinator`` run their role without the fleet's
command line (a deployed world or coordinator needs no fleet/ package)."""

from __future__ import annotations

import subprocess
import sys

from support import REPO


def _imports_of(argv: list[str]) -> tuple[subprocess.CompletedProcess, set[str]]:
    p = subprocess.run([sys.executable, "-X", "importtime", *argv], capture_output=True,
                       text=True, cwd=REPO, timeout=120)
    mods = {line.split("|")[-1].strip().split(".")[0] for line in p.stderr.splitlines()
            if line.startswith("import time:")}
    return p, mods


def test_python_m_world_sim_renders_without_fleet(tmp_path):
    png = tmp_path / "w.png"
    p, mods = _imports_of(["-m", "world_sim", "--snapshot", str(png)])
    assert p.returncode == 0, p.stderr[-2000:]
    assert png.stat().st_size > 10_000
    assert "world_sim" in mods and "fleet" not in mods


def test_python_m_coordinator_without_fleet():
    p, mods = _imports_of(["-m", "coordinator", "--help"])
    assert p.returncode == 0 and "--state-dir" in p.stdout
    assert "coordinator" in mods and "fleet" not in mods


def test_bad_option_is_a_clear_error():
    p = subprocess.run([sys.executable, "-m", "world_sim", "--await", "nobody"],
                       capture_output=True, text=True, cwd=REPO, timeout=60)
    assert p.returncode == 2 and "--await 'nobody'" in p.stderr
