"""The shape of the code base: dependencies point one way, no import cycles, no private names borrowed
across modules, no stage imports another, and every sub-package says what lives in it."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pipeline", "stages")


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = path
    return out


MODULES = _modules()


def _resolve(module: str, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".")
    if not MODULES[module].name == "__init__.py":
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(module: str) -> list[tuple[str, str | None]]:
    """(imported module, imported name or None) for every import in the module, at any depth."""
    tree = ast.parse(MODULES[module].read_text())
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, None) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(module, node)
            for a in node.names:
                sub = f"{target}.{a.name}"
                out.append((sub, None) if sub in MODULES else (target, a.name))
    return [(m, n) for m, n in out if m.split(".")[0] in PACKAGES]


GRAPH = {m: sorted({t for t, _ in _imports(m) if t in MODULES and t != m}) for m in MODULES}


def test_no_import_cycles():
    """Between project modules, counting imports inside functions too (package __init__ re-exports of
    their own sub-modules excepted)."""
    state, stack, cycles = {}, [], []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for t in GRAPH[m]:
            if m.startswith(t + ".") or t.startswith(m + "."):
                continue  # a package and its own sub-modules
            if state.get(t) == 1:
                cycles.append(stack[stack.index(t):] + [t])
            elif t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in MODULES:
        if m not in state:
            visit(m)
    assert not cycles, f"import cycles: {cycles[:3]}"


def test_no_private_name_is_imported_from_another_module():
    found = [f"{m} imports {t}.{n}" for m in MODULES for t, n in _imports(m)
             if n and n.startswith("_") and not n.startswith("__") and t != m]
    assert not found, found


def test_dependencies_point_one_way():
    """stages -> pipeline.geometry / fabrication / reports -> numpy; geometry imports no stage, no
    engine, no config; no stage imports another stage."""
    bad = []
    for m, targets in GRAPH.items():
        for t in targets:
            if m.startswith("pipeline.geometry") and not (t.startswith("pipeline.geometry") or t == "pipeline.errors"):
                bad.append(f"{m} -> {t}")
            if m.startswith("pipeline.fabrication") and t.startswith(("stages", "pipeline.engine", "pipeline.config")):
                bad.append(f"{m} -> {t}")
            if m.startswith("stages.") and t.startswith("stages.") and t != "stages":
                bad.append(f"{m} -> {t}")
            if m.startswith("pipeline") and t.startswith("stages") and not (m == "pipeline.engine" and t == "stages"):
                bad.append(f"{m} -> {t}")
    assert not bad, bad


@pytest.mark.parametrize("package", sorted(m for m, p in MODULES.items() if p.name == "__init__.py"))
def test_every_package_says_what_lives_in_it(package):
    doc = ast.get_docstring(ast.parse(MODULES[package].read_text()))
    assert doc and len(doc) > 40, f"{package} has no docstring saying what lives there"


def test_no_issue_numbers_in_code():
    pattern = re.compile(r"\bissues? #?\d+\b", re.IGNORECASE)
    hits = [f"{p.relative_to(ROOT)}:{i}" for p in MODULES.values()
            for i, line in enumerate(p.read_text().splitlines(), 1) if pattern.search(line)]
    assert not hits, hits


def test_stage_modules_are_thin():
    """A stage module past ~300 lines is a sign that math belongs in geometry."""
    long = {p.name: n for p in (ROOT / "stages").glob("*.py")
            if (n := len(p.read_text().splitlines())) > 330}
    assert not long, long
