"""The repository stands on its own: nothing in it reads files from beside the checkout, and a clone
in an arbitrary folder, with nothing next to it, runs the bundled example and a quick subset of the
suite."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
QUICK = ["tests/pipeline/test_config.py", "tests/pipeline/test_io.py", "tests/pipeline/geometry/test_mesh.py",
         "tests/test_architecture.py"]


def test_no_code_test_or_benchmark_reads_outside_the_repository():
    pattern = re.compile(r"shared/meshes|\"shared\" / |\"/work/|'/work/|parents\[\d\]\.parent|ROOT\.parent|\.\./shared")
    hits = [f"{p.relative_to(ROOT)}:{i}" for folder in ("pipeline", "stages", "tests", "benchmarks", "configs")
            for p in (ROOT / folder).rglob("*") if p.suffix in (".py", ".yaml") and p.name != "test_standalone.py"
            for i, line in enumerate(p.read_text().splitlines(), 1) if pattern.search(line)]
    assert not hits, hits


@pytest.mark.skipif(not (ROOT / ".git").exists() or shutil.which("git") is None, reason="not a git checkout")
def test_a_clone_with_nothing_beside_it_runs_the_example_and_quick_tests(tmp_path):
    clone = tmp_path / "lonely" / "devfab"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True, timeout=300)
    assert sorted(p.name for p in clone.parent.iterdir()) == ["devfab"]
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST")}
    env["PYTHONPATH"] = str(clone)
    run = subprocess.run([sys.executable, "-m", "pipeline.cli", "run", "--until", "coarsen", "--out",
                          str(tmp_path / "out"), "--quiet"], cwd=clone, env=env, capture_output=True, text=True,
                         timeout=600)
    assert run.returncode == 0, run.stderr
    assert (tmp_path / "out" / "default" / "coarsen" / "mesh.ply").exists() or \
        (tmp_path / "out" / "default" / "coarsen" / "artifact" / "mesh.ply").exists()
    tests = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *QUICK], cwd=clone,
                           env=env, capture_output=True, text=True, timeout=900)
    assert tests.returncode == 0, tests.stdout[-3000:]
    assert " passed" in tests.stdout and "skipped" not in tests.stdout.splitlines()[-1], tests.stdout[-500:]
