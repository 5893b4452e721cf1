"""The restructured energy kernels against the implementation they replaced (kept verbatim in
``energies_reference``): every energy and gradient equal to ~1e-12 relative on irregular meshes
(valences 4–8, a boundary, the angle-weighted vertex normal, no precomputed topology, a zero-area
face)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from pipeline.geometry.developable import energies as D
from tests.meshdata import read_obj_geometry, trimesh_arrays
from tests.pipeline.geometry import energies_reference as R

SPOT = Path(__file__).resolve().parents[3] / "pipeline" / "data" / "spot.obj"
NAMES = list(D.ENERGIES)
RTOL = 1e-12


@pytest.fixture(scope="module")
def perturbed_spot():
    V, F = read_obj_geometry(SPOT)
    rng = np.random.default_rng(5)
    h = np.linalg.norm(V[F[:, 0]] - V[F[:, 1]], axis=1).mean()
    return V + 0.1 * h * rng.standard_normal(V.shape), F


@pytest.fixture(scope="module")
def open_sphere():
    """Perturbed icosphere(3) with a hole, random edge flips (valences 4–8 after the flips)."""
    rng = np.random.default_rng(9)
    V, F = trimesh_arrays(trimesh.creation.icosphere(subdivisions=3))
    F = F.copy()
    # flip every 7th edge shared by two faces where that keeps valences >= 4 (a varied valence mix)
    mesh = trimesh.Trimesh(V, F, process=False)
    val = np.bincount(mesh.edges_unique.ravel(), minlength=len(V))
    used = np.zeros(len(F), dtype=bool)
    for f1, f2 in mesh.face_adjacency[::7]:
        if used[f1] or used[f2]:
            continue
        shared = np.intersect1d(F[f1], F[f2])
        a, b = shared
        c = int(np.setdiff1d(F[f1], shared)[0])
        d = int(np.setdiff1d(F[f2], shared)[0])
        if val[a] <= 4 or val[b] <= 4:
            continue
        # keep the orientation of f1: (a, b, c) counter-clockwise with a -> b its edge
        i = int(np.flatnonzero(F[f1] == c)[0])
        a, b = F[f1, (i + 1) % 3], F[f1, (i + 2) % 3]
        F[f1] = (c, a, d)
        F[f2] = (d, b, c)
        val[a] -= 1
        val[b] -= 1
        val[c] += 1
        val[d] += 1
        used[f1] = used[f2] = True
    F = F[5:]
    V = V + 0.03 * rng.standard_normal(V.shape)
    return V, F


def _assert_same(new, ref):
    (E, G), (Er, Gr) = new, ref
    assert np.array_equal(np.isnan(E), np.isnan(Er))
    ok = ~np.isnan(Er)
    assert np.abs(Er[ok]).max() > 0
    np.testing.assert_allclose(E[ok], Er[ok], rtol=RTOL, atol=RTOL * np.abs(Er[ok]).max())
    gok = np.isfinite(Gr).all(axis=1)
    assert np.array_equal(np.isfinite(G).all(axis=1), gok)
    np.testing.assert_allclose(G[gok], Gr[gok], rtol=RTOL, atol=RTOL * np.abs(Gr[gok]).max())


@pytest.mark.parametrize("name", NAMES)
def test_same_as_reference_on_spot(name, perturbed_spot):
    V, F = perturbed_spot
    _assert_same(D.ENERGIES[name](V, F, D.star_topology(F, len(V))), R.ENERGIES[name](V, F))


@pytest.mark.parametrize("name", NAMES)
def test_same_as_reference_on_open_irregular_sphere(name, open_sphere):
    V, F = open_sphere
    val = np.bincount(trimesh.Trimesh(V, F, process=False).edges_unique.ravel(), minlength=len(V))
    assert {4, 5, 6, 7} <= set(val.tolist())
    _assert_same(D.ENERGIES[name](V, F), R.ENERGIES[name](V, F))


@pytest.mark.parametrize("name", ["cov_enhanced", "cov_enhanced_max"])
def test_same_as_reference_angle_weighted(name, perturbed_spot, open_sphere):
    for V, F in (perturbed_spot, open_sphere):
        new = D.ENERGIES[name](V, F, vertex_normal="angle")
        _assert_same(new, R.ENERGIES[name](V, F, vertex_normal="angle"))


@pytest.mark.parametrize("name", NAMES)
def test_same_as_reference_with_zero_area_face(name, open_sphere):
    V, F = open_sphere
    V = V.copy()
    V[F[40, 2]] = V[F[40, 0]]  # face 40 (and its neighbour over that edge) has zero area
    new, ref = D.ENERGIES[name](V, F), R.ENERGIES[name](V, F)
    assert np.isnan(ref[0]).any()
    _assert_same(new, ref)
