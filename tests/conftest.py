"""Shared fixtures. Test data helpers live in tests/meshdata.py (import them as tests.meshdata)."""

import pytest

from tests.meshdata import MESHES


@pytest.fixture(scope="session")
def meshes():
    """Folder of the real test meshes (bunny, spot, mountain, hemisphere, cone): tests/data."""
    assert MESHES.is_dir(), f"the test meshes are expected at {MESHES}"
    return MESHES
