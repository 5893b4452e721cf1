"""Cutter-against-model checks: the exact slab distance, the sphere-tree search, where the model enters."""

import numpy as np
import pytest

from pipeline.fabrication.collision import (TriangleSpheres, axis_distance_in_slab, cutter_penetration, lifted_positions,
                                            lifted_spans, span_penetration, span_samples)


def sampled_slab_distance(tip, axis, length, T, n=150):
    """Smallest distance to the axis line of dense barycentric samples of each triangle inside the slab."""
    a, b = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
    keep = a + b <= 1
    W = np.stack([1 - a[keep] - b[keep], a[keep], b[keep]], 1)
    P = np.einsum("sw,kwj->ksj", W, T)
    rel = P - tip[:, None]
    h = np.einsum("ksj,kj->ks", rel, axis)
    r = np.linalg.norm(rel - h[..., None] * axis[:, None], axis=2)
    return np.where((h >= 0) & (h <= length[:, None]), r, np.inf).min(axis=1)


def test_slab_distance_is_exact_against_dense_samples():
    rng = np.random.default_rng(3)
    k = 400
    T = rng.normal(size=(k, 3, 3))
    tip = 0.5 * rng.normal(size=(k, 3))
    axis = rng.normal(size=(k, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    length = rng.uniform(0.1, 2.0, k)
    d = axis_distance_in_slab(tip, axis, length, T)
    s = sampled_slab_distance(tip, axis, length, T)
    assert np.array_equal(np.isinf(d), np.isinf(s))           # misses the slab exactly when no sample is in it
    f = np.isfinite(s)
    assert np.all(d[f] <= s[f] + 1e-12)                        # never above a point of the triangle
    assert np.max(s[f] - d[f]) < 0.03                          # and within the sample spacing of the minimum
    assert (d == 0).sum() > 10                                 # some triangles are pierced by the axis


def test_compiled_slab_distance_matches_the_numpy_reference():
    """The compiled pair loop against the vectorised numpy version it replaced
    (tests/pipeline/fabrication/collision_reference.py), on random pairs and on degenerate ones: corners
    on the end planes, edges in them (no crossing), triangles along the axis."""
    from tests.pipeline.fabrication.collision_reference import axis_distance_in_slab_numpy

    rng = np.random.default_rng(11)
    k = 3000
    T = rng.normal(size=(k, 3, 3))
    tip = 0.5 * rng.normal(size=(k, 3))
    axis = np.zeros((k, 3))
    axis[:, 2] = 1.0
    axis[k // 2:] = rng.normal(size=(k - k // 2, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    length = rng.uniform(0.1, 2.0, k)
    T[:300, :, 2] = np.round(T[:300, :, 2])                    # corners and edges on the planes z = 0, 1
    tip[:300], length[:300] = 0.0, 1.0
    T[300:400, 1] = T[300:400, 0] + 0.7 * axis[300:400]          # an edge along the axis direction
    d = axis_distance_in_slab(tip, axis, length, T)
    want = axis_distance_in_slab_numpy(tip, axis, length, T)
    assert np.array_equal(np.isinf(d), np.isinf(want)) and np.array_equal(d == 0, want == 0)
    f = np.isfinite(d)
    assert np.allclose(d[f], want[f], rtol=0, atol=1e-12)
    assert (d == 0).sum() > 100 and np.isinf(d).sum() > 100


def test_grid_candidates_match_the_kdtree_search():
    """The grid search finds exactly the (segment, triangle) pairs of the k-d tree search it replaced
    (tests/pipeline/fabrication/collision_reference.py), sorted: on a bumpy sphere with triangles of
    very different sizes, short and long segments, segments of zero length, at three reaches.  A pair
    may differ only where the ball lies within rounding of the reach."""
    from scipy.spatial import ConvexHull

    from tests.pipeline.fabrication.collision_reference import near_segments_kdtree, segment_point_distance

    rng = np.random.default_rng(7)
    P = rng.normal(size=(600, 3))
    P /= np.linalg.norm(P, axis=1, keepdims=True)
    P[:60] *= 1.3
    F = ConvexHull(P).simplices
    spheres = TriangleSpheres(P, F)
    assert len(spheres.classes) >= 3
    A = rng.uniform(-1.6, 1.6, size=(300, 3))
    D = rng.normal(size=(300, 3))
    B = A + rng.uniform(0, 3.0, (300, 1)) * D / np.linalg.norm(D, axis=1, keepdims=True)
    B[:20] = A[:20]
    for reach in (0.01, 0.15, 0.6):
        si, fi = spheres.near_segments(A, B, reach)
        key = si * len(F) + fi
        assert np.all(np.diff(key) > 0)
        sj, fj = near_segments_kdtree(spheres, A, B, reach)
        got, want = set(key.tolist()), set((sj * len(F) + fj).tolist())
        odd = np.array(sorted(got ^ want), dtype=np.int64)
        if len(odd):
            s, f = odd // len(F), odd % len(F)
            gap = segment_point_distance(spheres.centers[f], A[s], B[s]) - spheres.radii[f] - reach
            assert np.abs(gap).max() < 1e-12
        assert len(want) > 100 and len(odd) <= 2


def test_slab_distance_cases():
    tip, axis, L = np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), np.array([2.0])
    pierced = np.array([[[-1, -1, 1.0], [2, -1, 1.0], [-1, 2, 1.0]]])
    beyond = pierced + [0, 0, 1.5]                             # z = 2.5, past the cutter's end
    beside = np.array([[[1.0, -1, 0.5], [1.0, 1, 0.5], [1.0, 0, 1.5]]])     # the plane x = 1
    tilted = np.array([[[0.5, 0, -1.0], [0.5, 1, -1.0], [1.5, 0, 3.0]]])     # crosses both end planes
    T = np.concatenate([pierced, beyond, beside, tilted])
    d = axis_distance_in_slab(np.repeat(tip, 4, 0), np.repeat(axis, 4, 0), np.repeat(L, 4), T)
    assert d[0] == 0 and np.isinf(d[1]) and np.isclose(d[2], 1.0)
    # the tilted triangle's nearest point inside 0 <= z <= 2 is on the edge x = 0.5 + (z + 1) / 4 at z = 0
    assert np.isclose(d[3], 0.75)


def test_sphere_tree_finds_every_entering_triangle():
    rng = np.random.default_rng(5)
    # a bumpy sphere with triangles of very different sizes
    from scipy.spatial import ConvexHull

    P = rng.normal(size=(400, 3))
    P /= np.linalg.norm(P, axis=1, keepdims=True)
    P[:40] *= 1.3
    F = ConvexHull(P).simplices
    tip = rng.uniform(-1.5, 1.5, size=(200, 3))
    axis = rng.normal(size=(200, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    length = rng.uniform(0.2, 3.0, 200)
    pen = cutter_penetration(tip, axis, length, 0.15, TriangleSpheres(P, F))
    T = P[F]
    for i in range(len(tip)):
        n = len(F)
        d = axis_distance_in_slab(np.repeat(tip[i:i + 1], n, 0), np.repeat(axis[i:i + 1], n, 0), np.full(n, length[i]), T)
        assert pen.depth[i] == max(0.0, 0.15 - d.min())
        if pen.depth[i] > 0:
            assert np.isclose(0.15 - d[pen.face[i]], pen.depth[i])
    assert 0 < (pen.depth > 0).sum() < len(tip)


def test_where_the_model_enters():
    """A flat grid: the own patch (label 0, y < 0) with the cutter 0.02 into it, its surroundings
    (label 2, y > 0) with a bump next to the cutter, joined to the patch through the grid, and a separate
    plate (label 1) across the axis: own, near and remote entries."""
    from pipeline.geometry.core.topology import face_adjacency

    x, y = np.linspace(0, 4, 17), np.linspace(-1, 1, 9)
    X, Y = np.meshgrid(x, y, indexing="ij")
    V = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    V[np.isclose(X.ravel(), 3.0) & np.isclose(Y.ravel(), 0.25), 2] = 0.15      # the bump
    idx = np.arange(X.size).reshape(X.shape)
    i, j = np.meshgrid(np.arange(16), np.arange(8), indexing="ij")
    i, j = i.ravel(), j.ravel()
    F = np.concatenate([np.stack([idx[i, j], idx[i + 1, j], idx[i + 1, j + 1]], 1),
                        np.stack([idx[i, j], idx[i + 1, j + 1], idx[i, j + 1]], 1)])
    label = np.where(V[F].mean(axis=1)[:, 1] < 0.05, 0, 2)
    plate = np.array([[3.5, -0.05, 0.1], [3.5, 0.05, 0.1], [3.5, 0.0, 0.3]])
    F = np.vstack([F, len(V) + np.arange(3)[None]])
    V = np.vstack([V, plate])
    label = np.r_[label, 1]
    radius = 0.2
    tip, axis, L = np.array([[0.0, 0.0, radius - 0.02]]), np.array([[1.0, 0.0, 0.0]]), np.array([4.0])
    spheres = TriangleSpheres(V, F)
    pen = cutter_penetration(tip, axis, L, radius, spheres, np.array([0]), label, face_adjacency(F))
    assert np.isclose(pen.depth_own[0], 0.02) and 0.03 < pen.depth_near[0] < 0.1
    assert np.isclose(pen.depth_remote[0], radius) and pen.depth[0] == pen.depth_remote[0]
    assert label[pen.face[0]] == 1
    # without the adjacency nothing counts as near: every other-label face is remote
    pen2 = cutter_penetration(tip, axis, L, radius, spheres, np.array([0]), label)
    assert pen2.depth_near[0] == 0 and pen2.depth_remote[0] == pen.depth_remote[0]
    assert np.isclose(pen2.depth_own[0], 0.02)


def test_lift_off_a_plane_and_a_limit():
    """Cutters lying on a plate z <= 0 (the scene in a random orientation) sunk by depths
    d: a plate in front of the cutter is cleared in one step, by a lift of exactly d along its normal;
    a lift limit below d leaves the position uncleared, unlifted, with its depth."""
    rng = np.random.default_rng(5)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    V = np.array([[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0.0]]) @ Q.T
    F = np.array([[0, 1, 2], [0, 2, 3]])
    r, d = 0.5, np.array([0.0, 0.005, 0.05, 0.2, 0.4])
    tip = np.stack([np.linspace(-2, 2, len(d)), np.zeros(len(d)), r - d], 1) @ Q.T
    axis = np.tile([0.0, 1.0, 0.0], (len(d), 1)) @ Q.T
    normal = np.tile([0.0, 0.0, 1.0], (len(d), 1)) @ Q.T
    length = np.full(len(d), 3.0)
    spheres = TriangleSpheres(V, F)
    depth = cutter_penetration(tip, axis, length, r, spheres).depth
    assert np.allclose(depth, d, atol=1e-12)
    out = lifted_positions(tip, axis, length, normal, r, spheres, depth, tol=0.01, max_lift=0.3)
    assert out.clear.tolist() == [True, True, True, True, False]
    assert np.allclose(out.lift, [0, 0, 0.05, 0.2, 0], atol=1e-12)          # within tolerance: not moved
    assert np.allclose(out.depth, [0, 0.005, 0, 0, 0.4], atol=1e-12)
    moved = cutter_penetration(tip + out.lift[:, None] * normal, axis, length, r, spheres).depth
    assert np.allclose(moved[out.clear], out.depth[out.clear], atol=1e-12)
    none = lifted_positions(tip, axis, length, normal, r, spheres, depth, tol=0.01, max_lift=0.0)
    assert none.clear.tolist() == [True, True, False, False, False] and np.all(none.lift == 0)


def test_a_bump_between_two_clear_positions_lifts_both():
    """Two cutters resting on a plate (z <= 0), 2 apart, a tent 0.05 high between them: each position
    is clear, the move between them is not (the cutter passes over the tent); lifting both ends by the
    move's depth clears it, a lift limit below it leaves both unclear and the move refused."""
    plate = np.array([[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0.0]])
    tent = np.array([[-0.1, -0.1, 0], [0.1, -0.1, 0], [0.1, 0.1, 0], [-0.1, 0.1, 0], [0, 0, 0.05]])
    V = np.vstack([plate, tent])
    F = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 8], [5, 6, 8], [6, 7, 8], [7, 4, 8]])
    r = 0.5
    tip = np.array([[-1.0, -1.0, r], [1.0, -1.0, r]])
    axis = np.tile([0.0, 1.0, 0.0], (2, 1))
    normal = np.tile([0.0, 0.0, 1.0], (2, 1))
    length = np.full(2, 2.0)
    spheres = TriangleSpheres(V, F)
    depth = cutter_penetration(tip, axis, length, r, spheres).depth
    assert np.all(depth == 0)
    d = span_penetration(tip, axis, length, r, spheres, np.array([0]))
    assert d[0] == pytest.approx(0.05, abs=1e-12)           # the interior sample at x = 0 is over the apex
    lift = lifted_positions(tip, axis, length, normal, r, spheres, depth, tol=0.01, max_lift=0.3)
    out, span_ok = lifted_spans(tip, axis, length, normal, r, spheres, lift, np.array([True]), depth, 0.01, 0.3)
    assert out.clear.all() and span_ok.tolist() == [True] and np.allclose(out.lift, 0.05, atol=1e-12)
    assert span_penetration(tip + out.lift[:, None] * normal, axis, length, r, spheres, np.array([0]))[0] <= 0.01
    out, span_ok = lifted_spans(tip, axis, length, normal, r, spheres, lift, np.array([True]), depth, 0.01, 0.02)
    assert not out.clear.any() and span_ok.tolist() == [False] and np.all(out.lift == 0)
    out, span_ok = lifted_spans(tip, axis, length, normal, r, spheres, lift, np.array([False]), depth, 0.01, 0.3)
    assert out.clear.all() and span_ok.tolist() == [False] and np.all(out.lift == 0)    # not one move: untouched


def test_span_samples_bound_the_travel_and_nest():
    """Enough interior points that no cutter point travels more than the step between two; the counts
    are 2^j − 1, so the 15 default points are among them, and the finer check never reads less."""
    rng = np.random.default_rng(2)
    t = 12
    tip = np.cumsum(rng.normal(scale=2.0, size=(t, 3)), axis=0)
    axis = rng.normal(size=(t, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    length = rng.uniform(1.0, 4.0, t)
    first = np.arange(t - 1)
    n = span_samples(tip, axis, length, first, step=0.1)
    sweep = (np.linalg.norm(np.diff(tip, axis=0), axis=1)
             + np.linalg.norm(np.diff(axis, axis=0), axis=1) * np.maximum(length[:-1], length[1:]))
    assert np.all(np.log2(n + 1) % 1 == 0) and n.min() >= 15 and n.max() <= 255
    assert np.all((sweep / (n + 1) <= 0.1) | (n == 255))
    assert np.array_equal(span_samples(tip, axis, length, first, step=1e3), np.full(t - 1, 15))
    # a wavy floor under the moves: the finer check finds at least what the default one does
    x, y = np.meshgrid(np.linspace(-30, 30, 61), np.linspace(-30, 30, 61), indexing="ij")
    V = np.column_stack([x.ravel(), y.ravel(), np.sin(x.ravel()) * np.cos(0.7 * y.ravel())])
    i, j = np.meshgrid(np.arange(60), np.arange(60), indexing="ij")
    a = (i * 61 + j).ravel()
    F = np.vstack([np.column_stack([a, a + 61, a + 1]), np.column_stack([a + 1, a + 61, a + 62])])
    spheres = TriangleSpheres(V, F)
    low = tip * [1, 1, 0] * 0.5 + [0, 0, 0.8]
    coarse = span_penetration(low, axis, length, 0.5, spheres, first)
    fine = span_penetration(low, axis, length, 0.5, spheres, first, step=0.1)
    assert np.all(fine >= coarse) and fine.max() > 0


def _room():
    """A floor z = 0 and a roof z = 2 over x in [-2, 2] (open towards ±x and ±y beyond), as triangles."""
    floor = np.array([[-20, -20, 0], [20, -20, 0], [20, 20, 0], [-20, 20, 0.0]])
    roof = np.array([[-2, -20, 2], [2, -20, 2], [2, 20, 2], [-2, 20, 2.0]])
    V = np.vstack([floor, roof])
    F = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    return V, F


def test_a_run_under_a_roof_leaves_sideways_and_a_closed_box_is_unreachable():
    from pipeline.fabrication.cl_program import escape_candidates, escape_directions, escape_path, reachable_runs

    V, F = _room()
    spheres = TriangleSpheres(V, F)
    r = 0.3
    depth_of = lambda t, a, ln: cutter_penetration(t, a, ln, r, spheres).depth      # noqa: E731
    # three positions along y, cutters lying on the floor along x (axis +x), under the roof's edge
    tip = np.array([[-1.0, y, r] for y in (-1.0, 0.0, 1.0)])
    axis = np.tile([1.0, 0.0, 0.0], (3, 1))
    length = np.full(3, 1.0)
    normal = np.tile([0.0, 0.0, 1.0], (3, 1))
    runs = np.array([[0, 3]])
    d, stuck = escape_directions(runs, tip, axis, length, normal, V, 5.0, depth_of, 0.01, 0.5 * r)
    assert not stuck.any()
    # straight up hits the roof; the ends leave along the first clear candidate; the middle keeps its normal
    cand = escape_candidates(normal, axis)
    assert np.array_equal(d[1], normal[1])
    for k in (0, 2):
        up_row, up = escape_path(tip[[k]], axis[[k]], length[[k]], normal[[k]], *_sphere(V, 5.0, length), 0.05)
        assert depth_of(up, axis[up_row], length[up_row]).max() > 0.01
        row, pts = escape_path(tip[[k]], axis[[k]], length[[k]], d[[k]], *_sphere(V, 5.0, length), 0.02)
        assert depth_of(pts, axis[row], length[row]).max() <= 0.01            # clear, checked finer
        assert any(np.allclose(d[k], c) for c in cand[k]) and not np.allclose(d[k], normal[k])
    # a closed box around the same positions: no way out, the run is given up end by end
    box = np.array([[-3, -3, -1], [3, -3, -1], [3, 3, -1], [-3, 3, -1], [-3, -3, 2], [3, -3, 2], [3, 3, 2], [-3, 3, 2.0]])
    quads = [[0, 1, 2, 3], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
    Fb = np.array([[q[0], q[1], q[2]] for q in quads] + [[q[0], q[2], q[3]] for q in quads])
    sb = TriangleSpheres(box, Fb)
    inside = lambda t, a, ln: cutter_penetration(t, a, ln, r, sb).depth      # noqa: E731
    runs, d, unreachable = reachable_runs(np.zeros(3, np.int64), np.zeros(3, bool), np.ones(2, bool), tip, axis,
                                          length, normal, box, 5.0, inside, 0.01, 0.5 * r)
    assert len(runs) == 0 and unreachable.sum() >= 2


def _sphere(V, clearance, length):
    from pipeline.fabrication.cl_program import clearance_sphere

    centre, radius = clearance_sphere(V, clearance)
    return centre, radius + 0.5 * float(length.max())


def test_reachable_runs_stop_after_their_rounds_with_cut_positions_never_marked():
    """Every way out blocked (depth 1 everywhere): each round gives up the run's two ends; after the
    last round the run left is cut and none of its positions is marked unreachable."""
    from pipeline.fabrication.cl_program import reachable_runs

    tip = np.array([[0.0, y, 0.3] for y in range(6)])
    axis, normal = np.tile([1.0, 0, 0], (6, 1)), np.tile([0, 0, 1.0], (6, 1))
    V = np.array([[-10, -10, -1], [10, 10, 1.0]])
    blocked = lambda t, a, ln: np.ones(len(t))      # noqa: E731
    runs, d, unreachable = reachable_runs(np.zeros(6, np.int64), np.zeros(6, bool), np.ones(5, bool), tip, axis,
                                          np.ones(6), normal, V, 1.0, blocked, 0.01, 0.5, rounds=2)
    assert runs.tolist() == [[1, 5]] and unreachable.tolist() == [True, False, False, False, False, True]
    assert np.array_equal(d, normal)
