"""Deviation of a traced patch's surface from the mesh: the region measured against grows until it
covers the surface's footprint, so a surface lying over faces beyond the patch's own is measured to
the faces under it, not to the region's far edge."""

from __future__ import annotations

import numpy as np

from pipeline.fabrication.ruled_surface import deviation_near_faces, fit_ruled_patch
from pipeline.geometry.core.topology import face_adjacency


def _grid(n: int):
    """Unit squares over [0, n]², two triangles each, in the plane z = 0."""
    x, y = np.meshgrid(np.arange(n + 1.0), np.arange(n + 1.0), indexing="ij")
    V = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (i * (n + 1) + j).ravel()
    b, c, d = a + (n + 1), a + (n + 2), a + 1
    F = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return V, F


def test_a_surface_over_faces_outside_the_patch_is_measured_to_the_faces_under_it():
    V, F = _grid(10)
    centroid_x = V[F].mean(axis=1)[:, 0]
    own = centroid_x < 1.0                       # the patch's own faces: one column at x in [0, 1]
    lift = 0.05
    t = np.linspace(0.5, 4.5, 5)                 # rulings over faces up to 4 columns away, 0.05 above
    A = np.column_stack([t, np.full(5, 0.5), np.full(5, lift)])
    B = np.column_stack([t, np.full(5, 9.5), np.full(5, lift)])
    surf = fit_ruled_patch(A, B, degree=1)
    adj = face_adjacency(F)
    fixed = deviation_near_faces(surf, V, F, adj, own, rings=2, max_rings=2)
    grown = deviation_near_faces(surf, V, F, adj, own, rings=2)
    assert fixed.max() > 2.0                     # the old fixed region: measured to its far edge
    np.testing.assert_allclose(grown, lift, atol=1e-9)


def test_a_surface_over_its_own_faces_is_not_measured_further_out():
    V, F = _grid(10)
    own = np.ones(len(F), bool)
    A = np.array([[1.0, 1.0, 0.2], [5.0, 1.0, 0.0], [9.0, 1.0, 0.2]])
    B = A + [0.0, 8.0, 0.0]
    surf = fit_ruled_patch(A, B, degree=1)
    dev = deviation_near_faces(surf, V, F, face_adjacency(F), own)
    np.testing.assert_allclose(dev, 0.2, atol=1e-9)  # the largest height of each span, at its outer ruling
