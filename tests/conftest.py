"""Shared fixtures. Test data helpers live in tests/meshdata.py (import them as tests.meshdata)."""

import subprocess
import sys

import pytest

from tests.meshdata import MESHES


@pytest.fixture(scope="session")
def meshes():
    """Folder of the real test meshes (bunny, spot, mountain, hemisphere, cone): tests/data."""
    assert MESHES.is_dir(), f"the test meshes are expected at {MESHES}"
    return MESHES


@pytest.fixture(scope="session")
def bundled_run(tmp_path_factory):
    """`devfab run` on the bundled example with the default config (the README's main job), once per
    test session, in a subprocess like a user's. Returns the run folder (``<out>/default``; the cache
    is ``<out>/cache``). Tests only read it: a test that reruns copies it first."""
    out = tmp_path_factory.mktemp("bundled") / "out"
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "run", "--out", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, proc.stderr
    return out / "default"
