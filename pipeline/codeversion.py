"""What a stage's result depends on in code: the project modules it imports, transitively, and the
versions of the third-party libraries those modules import.

The import graph is read from the source with :mod:`ast` (every ``import`` and ``from … import``,
including those inside functions, relative ones resolved), so nothing is imported to find it. A
stage's code version is the SHA-256 of the path and bytes of every project module in its closure,
plus the installed version of every distribution the closure imports: editing any module a stage
runs (a fabrication writer, a preview, ``io.write_mesh``) or upgrading a library whose output it
stores gives the stage a new cache key.
"""

from __future__ import annotations

import ast
import hashlib
from functools import lru_cache
from importlib import metadata
from pathlib import Path

PROJECT_PACKAGES = ("pipeline", "stages")
ROOT = Path(__file__).resolve().parents[1]


def module_path(name: str) -> Path | None:
    """Source file of project module ``name`` (a package's ``__init__.py``), or None if there is none."""
    parts = name.split(".")
    if parts[0] not in PROJECT_PACKAGES:
        return None
    base = ROOT.joinpath(*parts)
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def _resolve_relative(module: str, is_package: bool, level: int, target: str | None) -> str:
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (level - 1)] if level > 1 else base
    return ".".join(base + ([target] if target else []))


def _import_statements(node: ast.AST):
    """Every ``import`` / ``from … import`` statement under ``node``, at any depth: only the statement
    lists (bodies, ``else``/``finally`` blocks, exception handlers, match cases) are walked, since an
    expression cannot hold a statement; the same statements as ``ast.walk`` finds, visiting a tenth
    of the nodes."""
    for _, value in ast.iter_fields(node):
        if not isinstance(value, list):
            continue
        for child in value:
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                yield child
            elif isinstance(child, (ast.stmt, ast.excepthandler, ast.match_case)):
                yield from _import_statements(child)


@lru_cache(maxsize=None)
def _direct_imports(name: str, source: bytes) -> tuple[frozenset[str], frozenset[str]]:
    """(project modules, top-level external module names) imported anywhere in one module's source."""
    path = module_path(name)
    tree = ast.parse(source)
    project, external = set(), set()

    def add(mod: str):
        top = mod.split(".")[0]
        if top in PROJECT_PACKAGES:
            # the deepest prefix that is a module: `pipeline.geometry.core.topology.X` -> the module
            parts = mod.split(".")
            for k in range(len(parts), 0, -1):
                if module_path(".".join(parts[:k])) is not None:
                    project.add(".".join(parts[:k]))
                    break
        elif top:
            external.add(top)

    for node in _import_statements(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name)
        elif isinstance(node, ast.ImportFrom):
            target = node.module if not node.level else _resolve_relative(
                name, path is not None and path.name == "__init__.py", node.level, node.module)
            for alias in node.names:  # `from pkg import sub` may name a sub-module
                sub = f"{target}.{alias.name}"
                add(sub if module_path(sub) is not None else target)
    # importing a.b.c runs a/__init__ and a/b/__init__ too
    for mod in list(project):
        parts = mod.split(".")
        for k in range(1, len(parts)):
            if module_path(".".join(parts[:k])) is not None:
                project.add(".".join(parts[:k]))
    project.discard(name)
    return frozenset(project), frozenset(external)


def module_closure(name: str) -> tuple[list[str], list[str]]:
    """Project modules reachable from ``name`` through imports (``name`` included), sorted, and the
    top-level external module names they import, sorted."""
    seen, external, todo = set(), set(), [name]
    while todo:
        mod = todo.pop()
        if mod in seen:
            continue
        path = module_path(mod)
        if path is None:
            continue
        seen.add(mod)
        proj, ext = _direct_imports(mod, path.read_bytes())
        external |= ext
        todo.extend(proj - seen)
    return sorted(seen), sorted(external)


@lru_cache(maxsize=1)
def _distributions() -> dict[str, list[str]]:
    return metadata.packages_distributions()


def library_versions(modules: list[str]) -> dict[str, str]:
    """Installed version of the distribution of each top-level module name (standard-library and
    unknown names are left out)."""
    dists = _distributions()
    out = {}
    for mod in modules:
        for dist in dists.get(mod, ()):
            version = _version(dist)
            if version is not None:
                out[dist] = version
    return dict(sorted(out.items()))


@lru_cache(maxsize=None)
def _version(dist: str) -> str | None:
    """Installed version of distribution ``dist`` (None if it is not installed), looked up once per
    process: every stage's closure asks for numpy's, scipy's, ..."""
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def code_version(module: str) -> str:
    """SHA-256 (hex) of the sources of :func:`module_closure` of ``module`` and the versions of the
    libraries it imports."""
    mods, external = module_closure(module)
    h = hashlib.sha256(b"devfab-code-v2")
    for mod in mods:
        path = module_path(mod)
        h.update(path.relative_to(ROOT).as_posix().encode() + b"\0")
        h.update(hashlib.sha256(path.read_bytes()).digest())
    for dist, version in library_versions(external).items():
        h.update(f"{dist}=={version}\0".encode())
    return h.hexdigest()
