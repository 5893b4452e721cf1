"""Strip deviation and strip removal: quad_mesh_distance against brute-force closest points; without_strips
keeps every other strip quad exactly, splits and opens patches, and renumbers the faces."""

import numpy as np
import pytest
from pipeline.geometry.core.distance import MeshDistance, closest_points_on_triangles
from pipeline.geometry.rulings.planarize import patch_quads, shared_end_points
from pipeline.geometry.rulings.strip_tables import DEVIATION_GRID, quad_areas, without_strips
from pipeline.geometry.rulings.traced_strips import quad_mesh_distance, strip_mesh_distance


def _height_field(n=24):
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    V = np.column_stack([x.ravel(), y.ravel(), 0.1 * np.sin(3 * x.ravel()) * np.cos(2 * y.ravel())])
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    F = np.vstack([np.column_stack([a, a + n, a + 1]), np.column_stack([a + 1, a + n, a + n + 1])])
    return V, F


def _grid_points(Q, samples):
    w = np.linspace(0.0, 1.0, samples)
    s, t = np.meshgrid(w, w, indexing="ij")
    s, t = s.ravel()[None, :, None], t.ravel()[None, :, None]
    return (1 - s) * ((1 - t) * Q[:, None, 0] + t * Q[:, None, 1]) + s * ((1 - t) * Q[:, None, 3] + t * Q[:, None, 2])


def test_quad_mesh_distance_matches_trimesh_and_is_exact_on_a_lifted_plane():
    V, F = _height_field()
    rng = np.random.default_rng(3)
    c = rng.uniform(0.2, 0.8, (20, 1, 3)) * [1, 1, 0]
    Q = c + rng.normal(scale=0.1, size=(20, 4, 3)) * [1, 1, 0.3]
    got = quad_mesh_distance(MeshDistance(V, F), Q, samples=6)
    # brute force: every sample point against every triangle (no search structure)
    P = _grid_points(Q, 6).reshape(-1, 3)
    T = V[F]
    PP, TT = np.repeat(P, len(T), axis=0), np.tile(T, (len(P), 1, 1))
    dist = np.linalg.norm(PP - closest_points_on_triangles(PP, TT[:, 0], TT[:, 1], TT[:, 2]), axis=1)
    assert np.allclose(got, dist.reshape(len(P), len(T)).min(axis=1).reshape(20, -1).max(axis=1), atol=1e-12)
    # a quad lying in a plane mesh is at distance 0; lifted by h, at distance h
    Vp, Fp = V * [1, 1, 0], F
    flat = Q * [1, 1, 0] * 0.5 + [0.25, 0.25, 0]
    assert quad_mesh_distance(MeshDistance(Vp, Fp), flat).max() < 1e-12
    assert np.allclose(quad_mesh_distance(MeshDistance(Vp, Fp), flat + [0, 0, 0.03]), 0.03, atol=1e-12)
    # the strips between consecutive rulings are the quads (A_j, B_j, B_{j+1}, A_{j+1})
    A, B = flat[:, 0], flat[:, 1]
    nxt = (np.arange(len(A)) + 1) % len(A)
    md = MeshDistance(V, F)
    assert np.array_equal(strip_mesh_distance(md, A, B, samples=7),
                          quad_mesh_distance(md, np.stack([A, B, B[nxt], A[nxt]], 1), samples=7))


def test_final_strip_check_bounds_the_milling_deviation_of_linear_spans():
    """The strips stage keeps a strip only if its quad grid is within the limit; the milling stage
    measures the degree-1 surface through the same rulings at its own sample points.  Those lie on the
    strip grid, so the milling deviation of every span is at most the strip deviation."""
    from pipeline.fabrication.ruled_surface import deviation_from_surface, fit_ruled_patch

    V, F = _height_field(48)
    V[:, 2] = 0.02 * np.sin(40 * V[:, 0]) * np.cos(30 * V[:, 1])      # bumps finer than a strip
    md = MeshDistance(V, F)
    rng = np.random.default_rng(7)
    s = np.linspace(0.1, 0.9, 9)
    A = np.column_stack([s, 0.15 + 0.05 * rng.random(9), 0.05 * rng.normal(size=9)])
    B = np.column_stack([s + 0.05 * rng.normal(size=9), 0.85 - 0.05 * rng.random(9), 0.05 * rng.normal(size=9)])
    milled = deviation_from_surface(fit_ruled_patch(A, B, degree=1), md)
    strips = quad_mesh_distance(md, np.stack([A[:-1], B[:-1], B[1:], A[1:]], axis=1), samples=DEVIATION_GRID)
    assert np.all(milled <= strips + 1e-12)
    # the coarser grid the check used before misses some of them (the reason for the finer one)
    assert np.any(milled > quad_mesh_distance(md, np.stack([A[:-1], B[:-1], B[1:], A[1:]], axis=1), samples=9) + 1e-9)


def _patches():
    """Three patches over 12 rulings: open 0..4 (edge, regions 10..13), closed 5..10 (ruling 10 repeats
    ruling 5's ends; traced), open 11, 4 (two rulings, the second read backwards)."""
    rng = np.random.default_rng(0)
    ends = rng.normal(size=(12, 2, 3))
    ends[10] = ends[5]
    rulings = [np.arange(5), np.arange(5, 11), np.array([11, 4])]
    rev = [np.zeros(5, bool), np.zeros(6, bool), np.array([False, True])]
    arrays = {"ruling_ends": ends, "patch_rulings": np.concatenate(rulings), "patch_reversed": np.concatenate(rev),
              "patch_ptr": np.array([0, 5, 11, 13]), "patch_strips": np.array([10, 11, 12, 13, -1, -1, -1, -1, -1, -1]),
              "patch_closed": np.array([False, True, False]), "patch_traced": np.array([False, True, False]),
              # tagged with the old strip number, to follow each strip through the renumbering
              "strip_planarity": np.arange(10.0), "strip_region_planarity": 100 + np.arange(10.0),
              "strip_deviation": 200 + np.arange(10.0)}
    face_strip = np.repeat(np.arange(10), 3)
    face_strip = np.concatenate([face_strip, [-1, -1]])
    face_patch = np.where(face_strip >= 0, np.searchsorted([4, 9, 10], face_strip, side="right"), -1)
    return arrays, face_patch, face_strip


def _quads(arrays):
    index, _ = shared_end_points(arrays["ruling_ends"], 1e-12)
    return patch_quads(index, arrays["patch_rulings"], arrays["patch_reversed"], arrays["patch_ptr"])


def test_without_strips_keeps_every_other_quad_and_opens_closed_patches():
    arrays, face_patch, face_strip = _patches()
    old = _quads(arrays)
    keep = np.ones(10, bool)
    keep[[1, 6, 8, 9]] = False        # open patch: strip 1; closed: strips 2 and 4 of it; the 2-ruling patch
    up, fp, fs = without_strips(arrays, face_patch, face_strip, keep)
    new = {**arrays, **up}
    kept_old = new["strip_planarity"].astype(int)
    # every kept strip is the same quad, every lost one is gone, and all per-strip arrays agree
    assert sorted(kept_old) == sorted(np.flatnonzero(keep))
    assert np.array_equal(_quads(new), old[kept_old])
    assert np.array_equal(new["strip_region_planarity"], 100 + kept_old)
    assert np.array_equal(new["strip_deviation"], 200 + kept_old)
    assert np.array_equal(new["patch_strips"], arrays["patch_strips"][kept_old])
    # open patch: [0] and [2, 3]; the closed one (strips 4..8) read on from after its first lost strip
    # (6): 7, lost 8, then round to 4, 5; the two-ruling patch is gone
    runs = [list(kept_old[a - i:b - i - 1]) for i, (a, b) in enumerate(zip(new["patch_ptr"][:-1], new["patch_ptr"][1:]))]
    assert runs == [[0], [2, 3], [7], [4, 5]]
    assert not new["patch_closed"].any()
    assert np.array_equal(new["patch_traced"], [False, False, True, True])
    # faces follow their strips; the faces of lost strips and those outside stay outside
    lost = np.isin(face_strip, np.flatnonzero(~keep)) | (face_strip < 0)
    assert np.all(fs[lost] == -1) and np.all(fp[lost] == -1)
    assert np.array_equal(kept_old[fs[~lost]], face_strip[~lost])
    strip_patch = np.repeat(np.arange(len(runs)), [len(r) for r in runs])
    assert np.array_equal(fp[~lost], strip_patch[fs[~lost]])


def test_without_strips_keeping_all_changes_nothing():
    arrays, face_patch, face_strip = _patches()
    up, fp, fs = without_strips(arrays, face_patch, face_strip, np.ones(10, bool))
    for key, val in up.items():
        assert np.array_equal(val, arrays[key]), key
    assert np.array_equal(fp, face_patch) and np.array_equal(fs, face_strip)



def test_without_strips_keeping_none_leaves_no_patch_and_no_covered_face():
    arrays, face_patch, face_strip = _patches()
    up, fp, fs = without_strips(arrays, face_patch, face_strip, np.zeros(10, bool))
    assert up["patch_ptr"].tolist() == [0] and len(up["patch_rulings"]) == 0
    assert np.all(fp == -1) and np.all(fs == -1)

@pytest.mark.parametrize("lost, patches", [([0], 3), ([4], 3), ([0, 4], 3), ([0, 2], 4)])
def test_closed_patch_losing_strips_opens_into_runs(lost, patches):
    arrays, face_patch, face_strip = _patches()
    keep = np.ones(10, bool)
    keep[[4 + j for j in lost]] = False
    up, _, _ = without_strips(arrays, face_patch, face_strip, keep)
    new = {**arrays, **up}
    kept_old = new["strip_planarity"].astype(int)
    assert np.array_equal(_quads(new), _quads(arrays)[kept_old])
    # the closed patch becomes one open run when one strip goes or two neighbours across the wrap
    # (strips 4 and 0 of it), two runs when two strips apart go
    assert len(new["patch_ptr"]) - 1 == patches and not new["patch_closed"].any()


def test_quad_areas_of_planar_quads_match_the_shoelace_formula():
    """Convex planar quads, turned into 3-D at random: the two-triangle area is the polygon's."""
    rng = np.random.default_rng(7)
    ang = np.sort(rng.uniform(0, 2 * np.pi, (30, 4)), axis=1)
    r = rng.uniform(0.5, 2.0, (30, 1))                                    # on a circle: convex
    P = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=2)              # (30, 4, 2), counter-clockwise
    x, y = P[..., 0], P[..., 1]
    shoelace = 0.5 * np.abs((x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y).sum(axis=1))
    Q3, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    Q = np.concatenate([P, np.zeros((30, 4, 1))], axis=2) @ Q3.T + rng.normal(size=3)
    # corners in the quad order (A_j, B_j, B_{j+1}, A_{j+1}) around the polygon
    assert np.allclose(quad_areas(Q), shoelace, rtol=1e-12)
