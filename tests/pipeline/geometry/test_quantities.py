"""Geometric quantities, checked against libigl and against geometric facts."""

from __future__ import annotations

import igl
import numpy as np
import pytest
import trimesh

from pipeline.geometry.core import topology as M
from pipeline.geometry.core import quantities as Q
from tests.meshdata import MESHES, icosahedron, read_obj_geometry, torus


@pytest.fixture(scope="module")
def spot():
    return read_obj_geometry(MESHES / "spot.obj")


@pytest.fixture(scope="module")
def mountain():
    return read_obj_geometry(MESHES / "mountain.obj")


def grid(n=6, z=None, seed=None):
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    V = np.stack([i.ravel(), j.ravel(), np.zeros(n * n)], 1).astype(float)
    if z is not None:
        V[:, 2] = z(V[:, 0], V[:, 1])
    if seed is not None:
        V[:, :2] += np.random.default_rng(seed).uniform(-0.2, 0.2, (n * n, 2))
    a, b = i[:-1, :-1].ravel(), j[:-1, :-1].ravel()
    k = lambda x, y: x * n + y  # noqa: E731
    F = np.concatenate([np.stack([k(a, b), k(a + 1, b), k(a + 1, b + 1)], 1),
                        np.stack([k(a, b), k(a + 1, b + 1), k(a, b + 1)], 1)])
    return V, F.astype(np.int64)


def random_rotation(seed):
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


def perturbed(V, seed=0, eps=0.01):
    return V + np.random.default_rng(seed).normal(scale=eps, size=V.shape)


# ----------------------------------------------------------------------------- libigl oracles


@pytest.mark.parametrize("which", ["spot", "mountain"])
def test_angles_areas_lengths_match_libigl(which, request):
    V, F = request.getfixturevalue(which)
    V = perturbed(V, 1, 1e-3)
    np.testing.assert_allclose(Q.corner_angles(V, F), igl.internal_angles(V, F), atol=1e-12)
    np.testing.assert_allclose(2 * Q.face_areas(V, F), igl.doublearea(V, F), rtol=1e-12,
                               atol=1e-15)
    np.testing.assert_allclose(Q.corner_edge_lengths(V, F), igl.edge_lengths(V, F), rtol=1e-12)


@pytest.mark.parametrize("which", ["spot", "mountain"])
@pytest.mark.parametrize("kind,ikind", [("voronoi", igl.MASSMATRIX_TYPE_VORONOI),
                                        ("barycentric", igl.MASSMATRIX_TYPE_BARYCENTRIC)])
def test_vertex_areas_match_libigl_massmatrix(which, kind, ikind, request):
    V, F = request.getfixturevalue(which)
    A = Q.vertex_areas(V, F, kind)
    np.testing.assert_allclose(A, igl.massmatrix(V, F, ikind).diagonal(), rtol=1e-10,
                               atol=1e-16)
    np.testing.assert_allclose(A.sum(), Q.face_areas(V, F).sum(), rtol=1e-12)


def test_voronoi_obtuse_fallback():
    # one obtuse triangle: obtuse corner gets A/2, the others A/4
    V = np.array([[0.0, 0, 0], [4, 0, 0], [2, 0.5, 0]])
    F = np.array([[0, 1, 2]])
    A = Q.face_areas(V, F)[0]
    np.testing.assert_allclose(Q.vertex_areas(V, F, "voronoi"), [A / 4, A / 4, A / 2])
    # a non-obtuse triangle: the cotan formula (equilateral -> A/3 each)
    Ve = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0]])
    np.testing.assert_allclose(Q.vertex_areas(Ve, F, "voronoi"), np.full(3, Q.face_areas(Ve, F)[0] / 3))
    with pytest.raises(ValueError):
        Q.vertex_areas(V, F, "cotan")


def test_angle_defect_matches_libigl_interior_and_is_zero_on_boundary(mountain):
    V, F = mountain
    K = Q.angle_defect(V, F)
    b = M.boundary_vertex_mask(F, len(V))
    assert b.sum() == 636
    np.testing.assert_allclose(K[~b], igl.gaussian_curvature(V, F)[~b], atol=1e-12)
    assert np.all(K[b] == 0.0)


def test_angle_defect_unreferenced_vertex_is_zero():
    V, F = icosahedron()
    V2 = np.vstack([V, [[5.0, 5, 5]]])
    K = Q.angle_defect(V2, F)
    assert K.shape == (13,) and K[-1] == 0.0
    np.testing.assert_allclose(K[:-1], Q.angle_defect(V, F))


# ----------------------------------------------------------------------------- Gauss-Bonnet


@pytest.mark.parametrize("builder,chi", [(icosahedron, 2), (torus, 0)])
def test_gauss_bonnet_closed(builder, chi):
    V, F = builder()
    V = perturbed(V, 3, 0.02)
    K = Q.angle_defect(V, F)
    assert abs(K.sum() - 2 * np.pi * chi) < 1e-10
    assert M.euler_characteristic(F, len(V)).tolist() == [chi]


def test_gauss_bonnet_spot(spot):
    V, F = spot
    assert abs(Q.angle_defect(V, F).sum() - 4 * np.pi) < 1e-9


def test_icosahedron_defect_value():
    V, F = icosahedron()
    np.testing.assert_allclose(Q.angle_defect(V, F), 2 * np.pi - 5 * np.pi / 3, atol=1e-12)


def test_flat_grid_zero_defect_and_dihedral():
    V, F = grid(7, seed=4)
    assert np.abs(Q.angle_defect(V, F)).max() < 1e-12
    assert np.abs(Q.dihedral_angles(V, F)).max() < 1e-12


# ----------------------------------------------------------------------------- dihedrals


def test_dihedral_icosahedron_all_positive_and_exact():
    V, F = icosahedron()
    d = Q.dihedral_angles(V, F)
    E, _ = M.unique_edges(F)
    assert d.shape == (len(E),) == (30,)
    # exterior (bending) angle of the icosahedron: π − arccos(−√5/3)
    np.testing.assert_allclose(d, np.pi - np.arccos(-np.sqrt(5) / 3), atol=1e-12)
    # inward orientation -> all negative
    np.testing.assert_allclose(Q.dihedral_angles(V, F[:, ::-1]), -d, atol=1e-12)


def test_dihedral_sign_mountain_and_valley():
    # two triangles hinged along the x axis
    for z, sign in [(-0.5, 1), (0.5, -1)]:
        V = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, 1, z], [0.5, -1, z]])
        F = np.array([[0, 1, 2], [1, 0, 3]])
        d = Q.dihedral_angles(V, F)
        E, _ = M.unique_edges(F)
        inner = (E[:, 0] == 0) & (E[:, 1] == 1)
        assert np.sign(d[inner][0]) == sign
        np.testing.assert_allclose(abs(d[inner][0]), 2 * np.arctan(abs(z)))
        assert np.all(d[~inner] == 0)  # boundary edges


def test_dihedral_magnitude_matches_trimesh_and_convexity(spot):
    V, F = spot
    tm = trimesh.Trimesh(V, F, process=False)
    E, _ = M.unique_edges(F)
    d = Q.dihedral_angles(V, F)
    adj_e = np.sort(tm.face_adjacency_edges, axis=1)
    key = E[:, 0] * len(V) + E[:, 1]
    pos = np.searchsorted(key, adj_e[:, 0] * len(V) + adj_e[:, 1])
    np.testing.assert_allclose(np.abs(d[pos]), tm.face_adjacency_angles, atol=1e-7)
    big = tm.face_adjacency_angles > 1e-3
    assert np.array_equal(d[pos][big] > 0, tm.face_adjacency_convex[big])


def test_dihedral_flat_needle_robust():
    # nearly flat hinge with a tiny angle: atan2 keeps relative accuracy
    eps = 1e-9
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, 1, -eps], [0.5, -1, -eps]])
    F = np.array([[0, 1, 2], [1, 0, 3]])
    d = Q.dihedral_angles(V, F)
    np.testing.assert_allclose(d.max(), 2 * eps, rtol=1e-6)


# ----------------------------------------------------------------------------- invariance


def test_rigid_motion_invariance(spot):
    V, F = spot
    R = random_rotation(7)
    W = V @ R.T + np.array([3.0, -2.0, 10.0])
    for fn in (Q.corner_angles, Q.face_areas, Q.corner_edge_lengths, Q.angle_defect,
               Q.dihedral_angles, Q.vertex_areas):
        np.testing.assert_allclose(fn(W, F), fn(V, F), atol=1e-9)
    np.testing.assert_allclose(Q.face_normals(W, F), Q.face_normals(V, F) @ R.T, atol=1e-9)
    np.testing.assert_allclose(Q.vertex_normals(W, F), Q.vertex_normals(V, F) @ R.T,
                               atol=1e-9)


def test_scaling_laws(spot):
    V, F = spot
    s = 2.5
    np.testing.assert_allclose(Q.face_areas(s * V, F), s**2 * Q.face_areas(V, F), rtol=1e-12)
    np.testing.assert_allclose(Q.corner_angles(s * V, F), Q.corner_angles(V, F), atol=1e-12)
    np.testing.assert_allclose(Q.dihedral_angles(s * V, F), Q.dihedral_angles(V, F),
                               atol=1e-12)


# ----------------------------------------------------------------------------- small facts


def test_normals_unit_outward_and_raw_twice_area():
    V, F = icosahedron()
    N = Q.face_normals(V, F)
    np.testing.assert_allclose(np.linalg.norm(N, axis=1), 1.0)
    centroids = V[F].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", N, centroids) > 0)
    raw = Q.face_normals_unnormalized(V, F)
    np.testing.assert_allclose(np.linalg.norm(raw, axis=1), 2 * Q.face_areas(V, F))
    Vn = Q.vertex_normals(V, F)
    np.testing.assert_allclose(Vn, V / np.linalg.norm(V, axis=1, keepdims=True), atol=1e-12)


def test_degenerate_face_gives_zero_normal_not_nan():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    F = np.array([[0, 1, 2]])
    assert np.all(Q.face_normals(V, F) == 0)
    assert np.all(np.isfinite(Q.corner_cotangents(V, F)))
    np.testing.assert_allclose(Q.corner_angles(V, F).sum(), np.pi)


def test_corner_angles_needle_accuracy():
    h = 1e-8
    V = np.array([[0.0, 0, 0], [1, 0, 0], [1, h, 0]])
    th = Q.corner_angles(V, [[0, 1, 2]])[0]
    np.testing.assert_allclose(th[0], np.arctan(h), rtol=1e-10)
    np.testing.assert_allclose(th[1], np.pi / 2, rtol=1e-12)
    np.testing.assert_allclose(th.sum(), np.pi, rtol=1e-14)


def test_edge_length_column_convention():
    V = np.array([[0.0, 0, 0], [3, 0, 0], [0, 4, 0]])
    F = np.array([[0, 1, 2]])
    # opposite corner 0: edge 1-2 (5); corner 1: edge 2-0 (4); corner 2: edge 0-1 (3)
    np.testing.assert_allclose(Q.corner_edge_lengths(V, F), [[5, 4, 3]])
    ev = Q.edge_vectors(V, F)[0]
    np.testing.assert_allclose(ev, [[-3, 4, 0], [0, -4, 0], [3, 0, 0]])
    E, fe = M.unique_edges(F)
    L = Q.unique_edge_lengths(V, E)
    np.testing.assert_allclose(L[fe[0]], [5, 4, 3])


def test_cotangents_match_angles(spot):
    V, F = spot
    np.testing.assert_allclose(Q.corner_cotangents(V, F), 1 / np.tan(Q.corner_angles(V, F)),
                               rtol=1e-9)


def test_angle_statistics():
    V, F = icosahedron()
    s = Q.angle_statistics(V, F)
    assert s["min"] == pytest.approx(60) and s["max"] == pytest.approx(60)
    assert s["mean"] == pytest.approx(60) and s["share_30_90"] == 1.0
    Vo = np.array([[0.0, 0, 0], [4, 0, 0], [2, 0.5, 0]])
    s = Q.angle_statistics(Vo, [[0, 1, 2]])
    assert s["share_30_90"] == 0.0 and s["max"] > 90
    assert s["mean"] == pytest.approx(60)


def test_dihedral_random_convex_hull_all_positive():
    P = np.random.default_rng(11).normal(size=(200, 3))
    hull = trimesh.convex.convex_hull(P)
    V, F = np.asarray(hull.vertices), np.asarray(hull.faces, dtype=np.int64)
    F, flipped = M.orient_outward(V, M.orient_consistently(F)[0])
    d = Q.dihedral_angles(V, F)
    assert len(d) == 3 * len(F) // 2
    assert np.all(d > -1e-9) and np.mean(d > 1e-6) > 0.9
    # Gauss-Bonnet on the hull, and total curvature (sum of positive defects) is 4π
    K = Q.angle_defect(V, F)
    assert np.all(K > -1e-12) and abs(K.sum() - 4 * np.pi) < 1e-9


def test_empty_faces_give_float_zeros():
    V = np.zeros((3, 3))
    F = np.zeros((0, 3), dtype=np.int64)
    for fn in (Q.angle_defect, Q.vertex_areas):
        out = fn(V, F)
        assert out.dtype == np.float64 and np.all(out == 0)
    assert Q.dihedral_angles(V, F).shape == (0,)


def test_cross_is_np_cross_bit_for_bit():
    rng = np.random.default_rng(3)
    for sa, sb in (((50, 3), (50, 3)), ((7, 3), (3,)), ((4, 6, 3), (4, 1, 3))):
        a, b = rng.normal(size=sa), rng.normal(size=sb)
        assert np.array_equal(Q.cross(a, b), np.cross(a, b))
