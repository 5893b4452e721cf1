"""Shared fixtures. Test data helpers live in tests/meshdata.py (import them as tests.meshdata)."""

import pytest

from tests.meshdata import MESHES


@pytest.fixture(scope="session")
def meshes():
    """Folder of the shared real meshes (bunny, spot, mountain, hemisphere, cone)."""
    assert MESHES.is_dir(), f"the shared meshes are expected at {MESHES} (../shared/meshes beside the checkout)"
    return MESHES
