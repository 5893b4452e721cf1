"""Exact point-to-mesh distances against brute force; Hausdorff sanity checks."""

import numpy as np
import pytest

from pipeline.geometry.core.distance import (
    MeshDistance,
    SegmentDistance,
    closest_points_on_mesh,
    closest_points_on_segments,
    closest_points_on_triangles,
    hausdorff_distance,
)


def _random_mesh(rng, n=6):
    """A bumpy (n x n) grid surface with uneven triangle sizes."""
    x, y = np.meshgrid(np.sort(rng.random(n)) * 3, np.sort(rng.random(n)) * 2)
    z = 0.3 * np.sin(2 * x) * np.cos(3 * y) + 0.05 * rng.standard_normal(x.shape)
    V = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return V, F


def _brute_force(V, F, P):
    k, m = len(P), len(F)
    T = V[F]
    PP = np.repeat(P, m, axis=0)
    cp = closest_points_on_triangles(PP, np.tile(T[:, 0], (k, 1)), np.tile(T[:, 1], (k, 1)), np.tile(T[:, 2], (k, 1)))
    D = np.linalg.norm(PP - cp, axis=1).reshape(k, m)
    return D.min(axis=1), cp.reshape(k, m, 3)[np.arange(k), D.argmin(axis=1)]


def test_closest_point_on_triangle_is_optimal():
    """The closed-form closest point is never farther than any of many sampled triangle points,
    and never beaten by them by more than the sampling error."""
    rng = np.random.default_rng(1)
    A, B, C = rng.normal(size=(3, 300, 3))
    Q = 2 * rng.normal(size=(300, 3))
    cp = closest_points_on_triangles(Q, A, B, C)
    d = np.linalg.norm(cp - Q, axis=1)
    u = rng.random((4000, 2))
    u[u.sum(1) > 1] = 1 - u[u.sum(1) > 1]
    S = A[:, None] + u[None, :, 0, None] * (B - A)[:, None] + u[None, :, 1, None] * (C - A)[:, None]
    ds = np.linalg.norm(S - Q[:, None], axis=2).min(axis=1)
    assert np.all(d <= ds + 1e-12)
    assert np.all(ds - d < 0.05 * (1 + ds))


def test_mesh_distance_matches_brute_force():
    rng = np.random.default_rng(0)
    V, F = _random_mesh(rng)
    P = np.concatenate([rng.normal(size=(300, 3)) * 2 + [1.5, 1, 0], V[:20] + 1e-3 * rng.normal(size=(20, 3))])
    pts, dist, fi = closest_points_on_mesh(V, F, P)
    d_bf, _ = _brute_force(V, F, P)
    np.testing.assert_allclose(dist, d_bf, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(pts - P, axis=1), dist, atol=1e-12)
    # the reported face really carries the reported point
    cp_f = closest_points_on_triangles(P, V[F[fi, 0]], V[F[fi, 1]], V[F[fi, 2]])
    np.testing.assert_allclose(cp_f, pts, atol=1e-12)



def test_mesh_distance_matches_brute_force_with_uneven_degenerate_and_unreferenced_parts():
    """A 20 x 20 bumpy grid (sizes differing by two orders of magnitude) with a sliver, a triangle
    collapsed to a segment and an unreferenced vertex among the query points: distances equal brute
    force over every triangle, near the surface and far from it."""
    rng = np.random.default_rng(5)
    V, F = _random_mesh(rng, n=20)
    V[:, 0] = V[:, 0] ** 3 / 9.0                      # cells from ~1e-4 to ~0.5 wide
    V = np.vstack([V, [[0.5, 0.5, 5.0]], [[1.0, 1.0, 0.2]], [[2.0, 1.0, 0.2]]])   # unreferenced, then two
    n = len(V)
    F = np.vstack([F, [[n - 2, n - 1, n - 1]], [[0, 1, n - 2]]])                     # collapsed, sliver
    P = np.concatenate([rng.normal(size=(400, 3)) * [3, 2, 1] + [1.5, 1, 0], V[::7] + 1e-4 * rng.normal(size=(len(V[::7]), 3)),
                        [[0.5, 0.5, 4.9]], 50 * rng.normal(size=(20, 3))])
    pts, dist, fi = MeshDistance(V, F).query(P)
    d_bf, _ = _brute_force(V, F, P)
    np.testing.assert_allclose(dist, d_bf, rtol=0, atol=1e-12)
    cp_f = closest_points_on_triangles(P, V[F[fi, 0]], V[F[fi, 1]], V[F[fi, 2]])
    np.testing.assert_allclose(cp_f, pts, atol=1e-12)


def test_triangle_hierarchy_partitions_the_triangles_into_nested_boxes():
    """Every triangle lies in exactly one leaf, of at most LEAF triangles unless they share a
    centroid, inside its leaf's box; every child box lies inside its parent's."""
    from pipeline.geometry.core.triangle_bvh import LEAF, TriangleBVH

    rng = np.random.default_rng(6)
    V, F = _random_mesh(rng, n=15)
    b = TriangleBVH(V, F)
    leaf = b.left < 0
    held = np.concatenate([b.order[s:s + c] for s, c in zip(b.start[leaf], b.count[leaf])])
    assert np.array_equal(np.sort(held), np.arange(len(F))) and b.count[leaf].max() <= LEAF
    T = V[F]
    for node in np.flatnonzero(leaf):
        f = b.order[b.start[node]:b.start[node] + b.count[node]]
        assert np.all(T[f].min(axis=1) >= b.lo[node] - 1e-15) and np.all(T[f].max(axis=1) <= b.hi[node] + 1e-15)
    inner = np.flatnonzero(~leaf)
    for child in (b.left[inner], b.right[inner]):
        assert np.all(b.lo[child] >= b.lo[inner] - 1e-15) and np.all(b.hi[child] <= b.hi[inner] + 1e-15)

def test_points_on_surface_have_zero_distance():
    rng = np.random.default_rng(2)
    V, F = _random_mesh(rng)
    w = rng.dirichlet([1, 1, 1], size=len(F))
    P = np.einsum("fk,fkd->fd", w, V[F])
    _, d, _ = MeshDistance(V, F).query(P)
    assert d.max() < 1e-12


def test_segments_against_brute_force():
    rng = np.random.default_rng(3)
    V = rng.normal(size=(30, 3))
    E = np.stack([np.arange(29), np.arange(1, 30)], 1)
    P = rng.normal(size=(200, 3))
    _, d, _ = SegmentDistance(V, E).query(P)
    k = len(P)
    cp = closest_points_on_segments(np.repeat(P, len(E), 0), np.tile(V[E[:, 0]], (k, 1)), np.tile(V[E[:, 1]], (k, 1)))
    d_bf = np.linalg.norm(cp - np.repeat(P, len(E), 0), axis=1).reshape(k, -1).min(axis=1)
    np.testing.assert_allclose(d, d_bf, atol=1e-12)


def test_hausdorff_identity_and_offset():
    rng = np.random.default_rng(4)
    V, F = _random_mesh(rng)
    assert hausdorff_distance(V, F, V, F) == pytest.approx(0.0, abs=1e-12)
    V2 = V + [0, 0, 0.25]
    h = hausdorff_distance(V, F, V2, F)
    assert 0 < h <= 0.25 + 1e-12
    assert hausdorff_distance(V2, F, V, F) == pytest.approx(h)
    assert h <= hausdorff_distance(V, F, V2, F, dense=True) <= 0.25 + 1e-12


def test_hausdorff_dense_is_a_tighter_lower_bound():
    rng = np.random.default_rng(5)
    V, F = _random_mesh(rng, n=8)
    V2 = V + 0.05 * rng.standard_normal(V.shape)
    h_v = hausdorff_distance(V, F, V2, F)
    h_d = hausdorff_distance(V, F, V2, F, dense=True)
    assert h_d >= h_v > 0
    # close to a Monte-Carlo estimate from random surface samples of both meshes
    w = rng.dirichlet([1, 1, 1], size=(len(F), 50))
    PA = np.einsum("fsk,fkd->fsd", w, V[F]).reshape(-1, 3)
    PB = np.einsum("fsk,fkd->fsd", w, V2[F]).reshape(-1, 3)
    h_s = max(MeshDistance(V2, F).query(PA)[1].max(), MeshDistance(V, F).query(PB)[1].max())
    assert 0.5 * h_s < h_d < 2.0 * h_s
