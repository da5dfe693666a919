"""The test plugin sits on top: the product's packages never import it."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def imported_roots(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    roots = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            roots.add(node.module.split(".")[0])
    return roots


def test_no_product_package_imports_mavtest():
    offenders = [str(p.relative_to(ROOT)) for pkg in ("sitl_plant", "companion", "mission")
                 for p in sorted((ROOT / pkg).rglob("*.py")) if "mavtest" in imported_roots(p)]
    assert offenders == []
    assert "mavtest" in imported_roots(ROOT / "tests" / "sitl" / "test_mavtest_readme.py")  # the scan sees imports
