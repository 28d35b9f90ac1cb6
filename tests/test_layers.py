"""The layers hold: each part of rgx imports only what its docstring's "May import:" line
allows, the parts form no cycle, only the bus imports zenoh, and the algorithms do no I/O.

A part is a package directly under ``rgx/`` (``rgx.algo``, ``rgx.transport``, ...) or a
module there (``rgx.center``, ...). Its rule is in the package's ``__init__`` docstring or
the module's own. Imports inside functions count too.
"""

from __future__ import annotations

import ast
import re
import sys
from graphlib import CycleError, TopologicalSorter
from pathlib import Path

import pytest

import rgx

ROOT = Path(rgx.__file__).parent
ALGO_LIBRARIES = {"numpy", "scipy", "ortools", "numba"}
NO_IO = {
    "asyncio",
    "io",
    "json",
    "logging",
    "multiprocessing",
    "os",
    "pathlib",
    "pickle",
    "shutil",
    "socket",
    "subprocess",
    "sys",
    "tempfile",
    "threading",
}


def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted(ROOT.rglob("*.py")):
        parts = p.relative_to(ROOT.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


MODULES = _modules()


def _part(module: str) -> str:
    return ".".join(module.split(".")[:2])


def _imports(path: Path) -> set[str]:
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
            if node.module == "rgx":  # from rgx import protocol
                found |= {f"rgx.{a.name}" for a in node.names}
    return found


def _rule(part: str) -> set[str] | None:
    """The parts ``part`` may import (None: any), from its docstring."""
    path = MODULES[part]
    doc = ast.get_docstring(ast.parse(path.read_text())) or ""
    m = re.search(r"^May import: (.*?)(?:\n\n|\Z)", doc, flags=re.M | re.S)
    assert m, f"{path}: the docstring has no 'May import:' line"
    text = m.group(1)
    if text.startswith("any part of rgx"):
        return None
    if text.startswith("nothing of rgx"):
        return set()
    named = set(re.findall(r"\brgx\.\w+", re.sub(r"\(.*?\)", "", text, flags=re.S)))
    unknown = named - set(MODULES)
    assert not unknown, f"{path}: 'May import:' names no such part: {sorted(unknown)}"
    return named


PARTS = sorted({_part(m) for m in MODULES if m != "rgx"})


def _edges() -> dict[str, set[str]]:
    edges: dict[str, set[str]] = {p: set() for p in PARTS}
    for module, path in MODULES.items():
        if module == "rgx":
            continue
        for imp in _imports(path):
            if imp.startswith("rgx.") and _part(imp) != _part(module):
                edges[_part(module)].add(_part(imp))
    return edges


def test_the_check_sees_the_whole_package():
    assert len(MODULES) > 40
    assert {"rgx.algo", "rgx.transport", "rgx.center", "rgx.cli"} <= set(PARTS)
    assert "rgx.node" in _edges()["rgx.center"]


@pytest.mark.parametrize("part", PARTS)
def test_each_part_imports_only_what_its_docstring_allows(part):
    allowed = _rule(part)
    if allowed is None:
        return
    bad = sorted(_edges()[part] - allowed)
    assert not bad, f"{part} imports {bad}; its 'May import:' line allows {sorted(allowed)}"


def test_the_root_package_imports_nothing_of_rgx():
    assert _rule("rgx") == set()
    assert not {i for i in _imports(MODULES["rgx"]) if i.startswith("rgx")}


def test_the_parts_form_no_cycle():
    try:
        order = list(TopologicalSorter(_edges()).static_order())
    except CycleError as exc:  # pragma: no cover - the failure message
        pytest.fail(f"import cycle between parts: {exc.args[1]}")
    assert order.index("rgx.algo") < order.index("rgx.center") < order.index("rgx.cli")


def test_only_the_bus_imports_zenoh():
    users = {m for m, p in MODULES.items() if any(i.split(".")[0] == "zenoh" for i in _imports(p))}
    assert users == {"rgx.transport.bus"}


def test_the_algorithms_import_no_io_and_nothing_above_them():
    for module, path in MODULES.items():
        if _part(module) != "rgx.algo":
            continue
        tops = {i.split(".")[0] for i in _imports(path)} - {"__future__"}
        libraries = {t for t in tops if t not in sys.stdlib_module_names and t != "rgx"}
        assert libraries <= ALGO_LIBRARIES, f"{module} imports {sorted(libraries)}"
        assert not tops & NO_IO, f"{module} imports {sorted(tops & NO_IO)}"
