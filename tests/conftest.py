"""Shared test fixtures: where the project's real meshes live (../shared/meshes beside the checkout)."""

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
MESHES = REPO.parent / "shared" / "meshes"


@pytest.fixture(scope="session")
def meshes() -> Path:
    """Folder of the shared real meshes (bunny, spot, mountain, hemisphere, cone)."""
    assert MESHES.is_dir(), f"the shared meshes are expected at {MESHES} (../shared/meshes beside the checkout)"
    return MESHES
