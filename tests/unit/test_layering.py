"""The import layering, read from the source with ``ast`` (nothing is imported).

The companion and the plant are the two ends of a wire and never import each other;
both speak it through ``mavwire``, which imports neither; the pure math does no I/O.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("mavwire", "companion", "sitl_plant", "mission")

FORBIDDEN: dict[str, set[str]] = {
    "companion": {"sitl_plant", "mission", "mavtest"},
    "sitl_plant": {"companion", "mission", "mavtest"},
    "mavwire": {"companion", "sitl_plant", "mission", "mavtest"},
}
"""Top-level packages each package may not import (at any depth, also inside functions)."""

PURE_MATH = (
    "companion/control/*.py",
    "sitl_plant/allocation.py",
    "sitl_plant/dynamics.py",
    "sitl_plant/flightcontrol.py",
    "sitl_plant/kernel.py",
    "sitl_plant/airframe.py",
    "sitl_plant/frames.py",
    "mavwire/schema.py",
)
"""Modules of pure math or pure definitions: no sockets, sessions, processes, threads or clock."""

NO_IO = (
    "mission/analysis.py",
    "mission/metrics.py",
    "mission/streaming.py",
    "mavwire/codec.py",
)
"""Modules that compute from what they are handed and do no I/O (a lock or a monotonic clock allowed)."""

IO_MODULES = {"socket", "select", "selectors", "ssl", "subprocess", "asyncio", "multiprocessing", "signal",
              "pathlib", "io", "sys", "zenoh", "serial", "urllib", "http", "mcap", "foxglove", "mavwire.link",
              "mavwire.zenoh_session", "mission.analyze"}
CLOCK_AND_THREADS = {"time", "threading"}


def _modules(pattern: str) -> list[Path]:
    return sorted(ROOT.glob(pattern))


def imports_of(path: Path, root: Path = ROOT) -> set[str]:
    """Every module ``path`` imports, by absolute dotted name (relative imports resolved
    against its place under ``root``)."""
    package = ".".join(path.relative_to(root).with_suffix("").parts[:-1])
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            names.add(module)
            names.update(f"{module}.{a.name}" for a in node.names)
    return names


def _hits(imported: set[str], banned: set[str]) -> list[str]:
    return sorted(n for n in imported if any(n == b or n.startswith(b + ".") for b in banned))


def test_every_package_is_found():
    found = {p.relative_to(ROOT).parts[0] for pkg in PACKAGES for p in _modules(f"{pkg}/**/*.py")}
    assert found == set(PACKAGES)
    assert all(_modules(pattern) for pattern in PURE_MATH + NO_IO), "an entry matches no file"


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_no_package_imports_across_the_wire(package):
    bad = {str(p.relative_to(ROOT)): _hits(imports_of(p), FORBIDDEN[package])
           for p in (ROOT / package).glob("**/*.py")}
    assert {k: v for k, v in bad.items() if v} == {}


def test_the_pure_math_does_no_io_and_reads_no_clock():
    bad = {str(p.relative_to(ROOT)): _hits(imports_of(p), IO_MODULES | CLOCK_AND_THREADS) for pattern in PURE_MATH
           for p in _modules(pattern)}
    assert {k: v for k, v in bad.items() if v} == {}


def test_the_analysis_does_no_io():
    bad = {name: _hits(imports_of(ROOT / name), IO_MODULES) for name in NO_IO}
    assert {k: v for k, v in bad.items() if v} == {}


def test_the_checker_sees_a_forbidden_import(tmp_path):
    """The checks can fail: an import at any depth, plain, from-style or relative, is seen."""
    src = tmp_path / "companion" / "sub" / "m.py"
    src.parent.mkdir(parents=True)
    src.write_text("import os\n\ndef f():\n    from sitl_plant.server import Plant\n    from ..x import y\n"
                   "    import zenoh.ext\n", encoding="utf-8")
    got = imports_of(src, root=tmp_path)
    assert _hits(got, FORBIDDEN["companion"]) == ["sitl_plant.server", "sitl_plant.server.Plant"]
    assert "companion.x.y" in got and _hits(got, IO_MODULES) == ["zenoh.ext"]
    assert _hits(got, CLOCK_AND_THREADS) == []
