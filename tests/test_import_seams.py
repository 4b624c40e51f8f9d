"""The seams between the packages, read from the source's import statements (every one, also
those inside functions): a robot and the coordinator know only the protocol and libraries, the
world knows only the protocol, the protocol knows nothing of the rest."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
OURS = {"protocol", "world_sim", "robots", "coordinator", "fleet", "bench", "tests"}
ALLOWED = {  # package -> the packages of ours it may import (besides itself)
    "protocol": set(),
    "robots": {"protocol"},
    "coordinator": {"protocol"},
    "world_sim": {"protocol"},
}


def imports(path: Path, package: str) -> list[tuple[int, str]]:
    """``(line, top-level package)`` of every import in a module of ``package`` (relative ones
    resolved against the module's folder; ``..`` if they climb out of the tree)."""
    depth = len(path.relative_to(REPO / package).parts) if path.is_relative_to(REPO) else 1
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name.split(".")[0]) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: inside the same package, unless it climbs out of it
                out.append((node.lineno, package if node.level <= depth else ".."))
            elif node.module:
                out.append((node.lineno, node.module.split(".")[0]))
    return out


def test_the_parser_sees_imports_inside_functions(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("import numpy\ndef f():\n    from world_sim.scene import Box\n")
    assert imports(f, "robots") == [(1, "numpy"), (3, "world_sim")]


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_package_imports_only_what_its_seam_allows(package):
    bad = []
    for path in sorted((REPO / package).rglob("*.py")):
        for line, top in imports(path, package):
            if top == ".." or (top in OURS and top != package and top not in ALLOWED[package]):
                bad.append(f"{path.relative_to(REPO)}:{line} imports {top}")
    assert not bad, "\n".join(bad)
