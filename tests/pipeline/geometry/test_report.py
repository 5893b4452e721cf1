"""The mesh summary of devfab inspect and the coarsen stage (pipeline.geometry.core.report)."""

import numpy as np
import pytest

from pipeline.geometry.core.report import mesh_report
from tests.meshdata import icosahedron


def test_mesh_report_contents():
    V, F = icosahedron()
    r = mesh_report(V, F)
    assert r["n_vertices"] == 12 and r["n_faces"] == 20 and r["n_edges"] == 30
    assert r["closed"] and r["nonmanifold_edges"] == 0 and r["nonmanifold_vertices"] == 0
    assert r["consistently_oriented"]
    assert r["angles"]["share_30_90"] == 1.0
    assert r["total_abs_angle_defect"] == pytest.approx(4 * np.pi)
    assert r["bbox_diagonal"] == pytest.approx(np.linalg.norm(V.max(0) - V.min(0)))
    # a report on a broken mesh does not raise
    Vf = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1]])
    r = mesh_report(Vf, [[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    assert r["nonmanifold_edges"] == 1 and r["nonmanifold_vertices"] is None
