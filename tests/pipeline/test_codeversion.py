"""Cache keys see all the code a stage runs: its transitive project imports and their libraries."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

from pipeline.codeversion import library_versions, module_closure

ROOT = Path(__file__).resolve().parents[2]
VERSIONS = """
import json
from pipeline.engine import discover_stages, stage_code_version
print(json.dumps({n: stage_code_version(s) for n, s in discover_stages().items()}))
"""


def _versions(tree: Path) -> dict:
    out = subprocess.run([sys.executable, "-c", VERSIONS], cwd=tree, capture_output=True, text=True,
                         env={"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin"}, check=True)
    return json.loads(out.stdout)


def _edit(path: Path) -> None:
    path.write_text(path.read_text() + "\n# an edit\n")


def test_closure_follows_imports_inside_functions_and_packages():
    mods, external = module_closure("stages.sheets")
    assert "pipeline.fabrication.dxf" in mods and "pipeline.fabrication" in mods   # package __init__ too
    assert "pipeline.io" in mods            # via artifacts -> write_mesh, imported inside a method
    assert not any(m.startswith("stages.") and m != "stages.sheets" for m in mods)
    assert "ezdxf" in external and "ezdxf" in library_versions(external)
    assert "json" not in library_versions(["json"])          # the standard library has no version


def test_editing_a_module_reruns_exactly_the_stages_that_import_it(tmp_path):
    tree = tmp_path / "repo"
    for pkg in ("pipeline", "stages"):
        shutil.copytree(ROOT / pkg, tree / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    before = _versions(tree)
    _edit(tree / "pipeline" / "fabrication" / "dxf.py")        # only the sheets stage writes DXF
    after = _versions(tree)
    changed = {n for n in before if before[n] != after[n]}
    assert changed == {"sheets"}
    _edit(tree / "pipeline" / "geometry" / "core" / "topology.py")   # everything stands on the core
    assert all(_versions(tree)[n] != after[n] for n in after)
