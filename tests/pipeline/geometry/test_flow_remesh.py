"""Small-angle repair between flow steps (pipeline.geometry.remeshing.small_angles), thesis §7.3.1, Fig. 7.14.

Every repaired mesh is checked for: minimum corner angle ≥ threshold, manifold (no non-manifold
edge or vertex), consistently oriented, same genus and boundary-loop count, no unreferenced
vertex, and no face flipped with respect to the nearest well-shaped face of the input.

No-op cost (the per-step path), measured with ``python tests/pipeline/geometry/test_flow_remesh.py``
on the 2-core dev machine while other jobs were running (load 3-5; best / median of 30-200 calls):
spot (5,856 faces) 0.37 / 0.4-0.6 ms, mountain (50,562 faces) 7 / 11-16 ms, against
1.6-2.6 ms / 21-36 ms for one ``corner_angles`` call.  A call that repairs 10 injected defects:
spot 14 / 15 ms, mountain 112 / 120 ms (per-pass topology dominates).  In real flows
(stages/develop.py, coarse spot with 1,564 faces and an open 1,058-face height field, L-BFGS
and fixed-step rounds with a subdivision) the median no-op call took 0.2 ms and a call that
repaired something 2.6-7 ms (max 23 ms); the minimum angle (3-10°) held at the end of each.
"""

from __future__ import annotations


import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from pipeline.geometry.core import topology as M
from pipeline.geometry.core import quantities as Q
from pipeline.geometry.remeshing.small_angles import repair_small_angles, small_angle_faces
from tests.meshdata import MESHES, read_obj_geometry


# --------------------------------------------------------------------------------- helpers


def _icosphere(level=3, noise=0.0, seed=0):
    m = trimesh.creation.icosphere(subdivisions=level)
    V = np.asarray(m.vertices, dtype=np.float64)
    if noise:
        V = V + np.random.default_rng(seed).normal(scale=noise, size=V.shape)
    return V, np.asarray(m.faces, dtype=np.int64)


def _torus(nu=24, nv=12, R=2.0, r=0.7):
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    u, v = 2 * np.pi * i.ravel() / nu, 2 * np.pi * j.ravel() / nv
    V = np.stack([(R + r * np.cos(v)) * np.cos(u), (R + r * np.cos(v)) * np.sin(u),
                  r * np.sin(v)], axis=1)

    def idx(a, b):
        return (a % nu) * nv + (b % nv)

    a, b = i.ravel(), j.ravel()
    F = np.concatenate([np.stack([idx(a, b), idx(a + 1, b), idx(a + 1, b + 1)], 1),
                        np.stack([idx(a, b), idx(a + 1, b + 1), idx(a, b + 1)], 1)])
    return V, F.astype(np.int64)


def _grid(n=8):
    """Open unit square, ``n × n`` vertices, every quad split along the same diagonal."""
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    V = np.stack([i.ravel() / (n - 1), j.ravel() / (n - 1), np.zeros(n * n)], axis=1)
    a, b = i[:-1, :-1].ravel(), j[:-1, :-1].ravel()

    def idx(x, y):
        return x * n + y

    F = np.concatenate([np.stack([idx(a, b), idx(a + 1, b), idx(a + 1, b + 1)], 1),
                        np.stack([idx(a, b), idx(a + 1, b + 1), idx(a, b + 1)], 1)])
    return V, F.astype(np.int64)


def _neighbours(F, n):
    E, _ = M.unique_edges(F)
    nb = [[] for _ in range(n)]
    for a, b in E.tolist():
        nb[a].append(b)
        nb[b].append(a)
    return nb


def _folds(V0, V, F, faces):
    """True if moving ``V0 → V`` turns one of ``faces`` more than 60° (a fold, not a defect)."""
    n0 = Q.face_normals(V0, F[faces])
    n1 = Q.face_normals(V, F[faces])
    return bool((np.einsum("ij,ij->i", n0, n1) < 0.5).any())


def _inject(V, F, rng, needles=10, caps=10, s=0.02, where=None):
    """Move vertices to make needles (a vertex onto a neighbour) and caps (a vertex onto the
    opposite edge of one of its faces), on disjoint neighbourhoods, never folding a face (the
    flow makes thin triangles, not folds; a folded input would defeat the orientation check).
    ``where`` restricts the moved vertices (boolean mask)."""
    V0, V = V, V.copy()
    nb = _neighbours(F, len(V))
    star = [[] for _ in range(len(V))]
    for f, t in enumerate(F.tolist()):
        for v in t:
            star[v].append(f)
    used = np.zeros(len(V), dtype=bool)
    ok = np.ones(len(V), dtype=bool) if where is None else where

    def ring(v):
        return [v] + nb[v] + [w for u in nb[v] for w in nb[u]]

    done = 0
    for v in rng.permutation(len(V)).tolist():
        if done >= needles:
            break
        if not ok[v] or not nb[v] or used[ring(v)].any():
            continue
        w = nb[v][rng.integers(len(nb[v]))]
        V[v] = V[w] + s * (V[v] - V[w])
        if _folds(V0, V, F, star[v]):
            V[v] = V0[v]
            continue
        used[ring(v)] = True
        done += 1
    done = 0
    for f in rng.permutation(len(F)).tolist():
        if done >= caps:
            break
        k = int(rng.integers(3))
        v, x, y = (int(F[f, (k + q) % 3]) for q in range(3))
        if not ok[v] or used[ring(v) + ring(x) + ring(y)].any():
            continue
        mid = 0.5 * (V[x] + V[y])
        V[v] = mid + s * (V[v] - mid)
        if _folds(V0, V, F, star[v]):
            V[v] = V0[v]
            continue
        used[ring(v) + ring(x) + ring(y)] = True
        done += 1
    return V


def _assert_repaired(V0, F0, V, F, thr, stats=None):
    """All the invariants of a repair of (V0, F0) into (V, F) at ``thr`` degrees."""
    assert V.dtype == np.float64 and F.dtype == np.int64 and F.shape[1] == 3
    theta = np.degrees(Q.corner_angles(V, F))
    assert theta.min() >= thr, f"min angle {theta.min():.3f}° < {thr}° (stats {stats})"
    assert F.min() >= 0 and F.max() < len(V)
    assert np.all(np.bincount(F.ravel(), minlength=len(V)) > 0), "unreferenced vertices"
    assert len(M.nonmanifold_edges(F)) == 0
    assert len(M.nonmanifold_vertices(F, len(V))) == 0
    assert M.is_consistently_oriented(F)
    assert sorted(M.genus(F, len(V)).tolist()) == sorted(M.genus(F0, len(V0)).tolist())
    assert len(M.boundary_loops(F)) == len(M.boundary_loops(F0))
    assert M.connected_components(F, len(V))[0] == M.connected_components(F0, len(V0))[0]
    # orientation against the input: each new face vs the nearest well-shaped input face
    good = np.degrees(Q.corner_angles(V0, F0)).min(axis=1) >= max(thr, 15.0)
    C0 = V0[F0[good]].mean(axis=1)
    N0 = Q.face_normals(V0, F0[good])
    _, nearest = cKDTree(C0).query(V[F].mean(axis=1))
    dots = np.einsum("ij,ij->i", Q.face_normals(V, F), N0[nearest])
    assert dots.min() > 0.0, f"{int((dots <= 0).sum())} faces flipped against the input"


# --------------------------------------------------------------------------------- no-op


def test_noop_returns_the_input_arrays():
    V, F = _icosphere(3, noise=0.002)
    st = {}
    V2, F2, changed = repair_small_angles(V, F, 5.0, stats=st)
    assert changed is False
    assert V2 is V and F2 is F
    assert st["flips"] == st["collapses"] == st["removals"] == st["passes"] == 0
    # threshold just below the true minimum: still a no-op; just above: a repair
    amin = np.degrees(Q.corner_angles(V, F).min())
    assert repair_small_angles(V, F, amin - 1e-6)[2] is False
    assert small_angle_faces(V, F, amin + 1e-6).size >= 1


def test_noop_on_real_mesh():
    V, F = read_obj_geometry(MESHES / "spot.obj")  # spot's minimum angle is about 10.2°
    V2, F2, changed = repair_small_angles(V, F, 3.0)
    assert not changed and V2 is V and F2 is F


def test_threshold_out_of_range():
    V, F = _icosphere(1)
    for bad in (-1.0, 60.0, 75.0):
        with pytest.raises(ValueError, match="min_angle_deg"):
            repair_small_angles(V, F, bad)
    assert repair_small_angles(V, F, 0.0)[2] is False


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cheap_check_agrees_with_corner_angles(seed):
    rng = np.random.default_rng(seed)
    V, F = _icosphere(2, noise=0.08, seed=seed)
    V[rng.integers(len(V))] = V[F[0, 1]]  # a zero-length edge
    th = Q.corner_angles(V, F)
    smallest = np.sort(th.ravel())[:6]
    for thr in np.concatenate([rng.uniform(0.001, 1.2, 20), smallest * (1 + 1e-9),
                               smallest * (1 - 1e-9)]):
        assert Q.any_angle_below(V, F, thr) == bool((th < thr).any())
    # exactly at an angle the two may round differently; only a false positive is allowed
    # there (it costs one corner_angles call), never a missed small angle
    for thr in smallest[1:]:
        assert Q.any_angle_below(V, F, thr)


# --------------------------------------------------------------------------------- closed meshes


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("thr", [3.0, 10.0])
def test_icosphere_injected_needles_and_caps(seed, thr):
    V0, F0 = _icosphere(3, noise=0.01, seed=seed)
    V = _inject(V0, F0, np.random.default_rng(seed), needles=12, caps=12)
    assert np.degrees(Q.corner_angles(V, F0)).min() < 2.0
    st = {}
    V2, F2, changed = repair_small_angles(V, F0, thr, stats=st)
    assert changed and st["remaining"] == 0
    assert st["flips"] > 0 and st["collapses"] > 0  # caps were flipped, needles collapsed
    _assert_repaired(V0, F0, V2, F2, thr, st)
    # a second call is a no-op
    V3, F3, again = repair_small_angles(V2, F2, thr)
    assert not again and V3 is V2 and F3 is F2


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_icosphere_heavy_jitter(seed):
    """Many overlapping bad triangles, as in a crumpled early flow."""
    V0, F0 = _icosphere(3)
    L = np.linalg.norm(V0[F0[:, 0]] - V0[F0[:, 1]], axis=1).mean()
    rng = np.random.default_rng(seed)
    star = [np.flatnonzero((F0 == v).any(axis=1)) for v in range(len(V0))]
    V = V0.copy()
    for v in np.tile(rng.permutation(len(V0)), 3).tolist():  # big random moves, no folds
        old = V[v].copy()
        V[v] = old + rng.normal(scale=0.4 * L, size=3)
        if _folds(V0, V, F0, star[v]):
            V[v] = old
    assert (np.degrees(Q.corner_angles(V, F0)).min(axis=1) < 10.0).sum() > 25
    st = {}
    V2, F2, _ = repair_small_angles(V, F0, 10.0, stats=st)
    _assert_repaired(V0, F0, V2, F2, 10.0, st)


def test_overlapping_needles_on_spot():
    """Vertices dragged onto neighbours along random edges, neighbourhoods overlapping."""
    V0, F0 = read_obj_geometry(MESHES / "spot.obj")
    rng = np.random.default_rng(7)
    E, _ = M.unique_edges(F0)
    V = V0.copy()
    star = [[] for _ in range(len(V0))]
    for f, t in enumerate(F0.tolist()):
        for v in t:
            star[v].append(f)
    for a, b in E[rng.choice(len(E), 300, replace=False)]:
        old = V[a].copy()
        V[a] = V[b] + rng.uniform(0.0, 0.05) * (V[a] - V[b])
        if _folds(V0, V, F0, star[a]):
            V[a] = old
    assert (np.degrees(Q.corner_angles(V, F0)).min(axis=1) < 5.0).sum() > 200
    st = {}
    V2, F2, changed = repair_small_angles(V, F0, 5.0, stats=st)
    assert changed and st["passes"] >= 2
    _assert_repaired(V0, F0, V2, F2, 5.0, st)


def test_spot_injected():
    V0, F0 = read_obj_geometry(MESHES / "spot.obj")
    V = _inject(V0, F0, np.random.default_rng(3), needles=25, caps=25, s=0.01)
    st = {}
    V2, F2, changed = repair_small_angles(V, F0, 8.0, stats=st)
    assert changed
    _assert_repaired(V0, F0, V2, F2, 8.0, st)
    # untouched regions stay untouched: most vertices keep their exact positions
    assert np.isin(V2.view([("", V2.dtype)] * 3), V0.view([("", V0.dtype)] * 3)).mean() > 0.95


def test_torus_keeps_genus_one():
    V0, F0 = _torus()
    V = _inject(V0, F0, np.random.default_rng(5), needles=8, caps=8, s=0.01)
    V2, F2, changed = repair_small_angles(V, F0, 10.0)
    assert changed and M.genus(F2).tolist() == [1]
    _assert_repaired(V0, F0, V2, F2, 10.0)


def test_repeated_calls_in_a_pseudo_flow():
    """Called after every step of a motion that keeps making needles and caps (vertices pulled
    onto neighbours or onto opposite edges): the minimum holds after every call."""
    V, F = _icosphere(2, noise=0.01)
    F0 = F.copy()
    rng = np.random.default_rng(4)
    thr, changes = 5.0, 0
    for _ in range(40):
        E, _ = M.unique_edges(F)
        V = V.copy()
        for a, b in E[rng.choice(len(E), 2, replace=False)]:
            V[a] += 0.9 * (V[b] - V[a])  # a needle
        v, x, y = F[rng.integers(len(F))]
        V[v] += 0.95 * (0.5 * (V[x] + V[y]) - V[v])  # a cap
        V += rng.normal(scale=0.002, size=V.shape)
        V, F, changed = repair_small_angles(V, F, thr)
        changes += changed
        assert np.degrees(Q.corner_angles(V, F)).min() >= thr
    assert changes > 5
    assert M.genus(F).tolist() == [0] and M.is_consistently_oriented(F)
    assert len(M.nonmanifold_edges(F)) == 0 and len(M.nonmanifold_vertices(F, len(V))) == 0
    assert len(F) < len(F0)


# --------------------------------------------------------------------------------- valence 3


@pytest.mark.parametrize("mode", ["corner", "edge"])
def test_valence3_vertices_from_face_splits(mode):
    """1→3 face splits at a point near a corner (needles) or near an edge (a cap)."""
    V0, F0 = _icosphere(3, noise=0.005)
    rng = np.random.default_rng(11)
    w = np.array([0.96, 0.02, 0.02]) if mode == "corner" else np.array([0.49, 0.49, 0.02])
    Vl, Fl = V0.tolist(), F0.tolist()
    for f in rng.choice(len(F0), 40, replace=False).tolist():
        x, y, z = Fl[f]
        Vl.append((w @ V0[[x, y, z]]).tolist())
        q = len(Vl) - 1
        Fl[f] = [x, y, q]
        Fl += [[y, z, q], [z, x, q]]
    V, F = np.asarray(Vl), np.asarray(Fl, dtype=np.int64)
    assert (M.valence(F) == 3).sum() >= 40
    st = {}
    V2, F2, changed = repair_small_angles(V, F, 10.0, stats=st)
    assert changed
    _assert_repaired(V0, F0, V2, F2, 10.0, st)


def test_valence3_spike_is_removed():
    """A tall valence-3 spike: its base edges cannot collapse (link condition), its spike edges
    cannot flip (the new edge exists) — only removing the vertex (3 faces → 1) fixes it."""
    V0, F0 = _icosphere(3)
    f = 100
    x, y, z = F0[f]
    L = np.linalg.norm(V0[x] - V0[y])
    p = V0[[x, y, z]].mean(axis=0) + 12 * L * Q.face_normals(V0, F0[[f]])[0]
    V = np.vstack([V0, p])
    q = len(V0)
    F = np.vstack([F0, [[y, z, q], [z, x, q]]])
    F[f] = [x, y, q]
    assert np.degrees(Q.corner_angles(V, F)).min() < 5.0
    st = {}
    V2, F2, changed = repair_small_angles(V, F, 5.0, stats=st)
    assert changed and st["removals"] == 1 and st["flips"] == st["collapses"] == 0
    assert len(V2) == len(V0) and len(F2) == len(F0)
    np.testing.assert_array_equal(V2, V0)  # the spike is gone, nothing else moved
    _assert_repaired(V0, F0, V2, F2, 5.0, st)


# --------------------------------------------------------------------------------- open meshes


@pytest.fixture(scope="module")
def mountain():
    return read_obj_geometry(MESHES / "mountain.obj")


def test_mountain_boundary_needles_and_caps(mountain):
    """Needles and caps on and next to the boundary of an open 50k-face mesh."""
    V0, F0 = mountain
    bmask = M.boundary_vertex_mask(F0, len(V0))
    near = bmask.copy()
    for _ in range(2):  # boundary vertices and two rings inside
        near[F0[near[F0].any(axis=1)].ravel()] = True
    V = _inject(V0, F0, np.random.default_rng(2), needles=15, caps=15, s=0.01, where=near)
    assert np.degrees(Q.corner_angles(V, F0)).min() < 2.0
    st = {}
    V2, F2, changed = repair_small_angles(V, F0, 5.0, stats=st)
    assert changed and st["remaining"] == 0
    _assert_repaired(V0, F0, V2, F2, 5.0, st)
    # the boundary did not move inward: every new boundary vertex lies on the input's boundary
    # polyline (interior-boundary collapses keep the boundary vertex, boundary collapses slide
    # along a boundary edge)
    d = _distance_to_polyline(V2[M.boundary_vertex_mask(F2, len(V2))], V[M.boundary_edges(F0)])
    L = np.linalg.norm(V0[F0[:, 0]] - V0[F0[:, 1]], axis=1).mean()
    assert d.max() < 1e-9 * L


def _distance_to_polyline(P, S):
    """Distance of each point ``P (k,3)`` to the nearest segment ``S (s,2,3)``."""
    A, D = S[:, 0], S[:, 1] - S[:, 0]
    out = np.empty(len(P))
    for i, p in enumerate(P):  # test helper, a few hundred points
        t = np.clip(np.einsum("ij,ij->i", p - A, D) / np.einsum("ij,ij->i", D, D), 0.0, 1.0)
        out[i] = np.linalg.norm(A + t[:, None] * D - p, axis=1).min()
    return out


def test_boundary_spike_with_all_vertices_on_the_boundary():
    """An ear (two boundary edges) pulled into a spike: its short edge joins two boundary
    vertices across the interior, so the fix must collapse along the boundary."""
    V0, F0 = _grid(8)
    corner = int(np.flatnonzero(M.valence(F0) == 2)[0])
    assert M.boundary_vertex_mask(F0)[F0[(F0 == corner).any(axis=1)]].all()
    V = V0.copy()
    V[corner] += 12.0 * (V0[corner] - V0.mean(axis=0))
    V[corner, 2] += 0.01
    assert np.degrees(Q.corner_angles(V, F0)).min() < 3.0
    st = {}
    V2, F2, changed = repair_small_angles(V, F0, 3.0, stats=st)
    assert changed and st["remaining"] == 0
    _assert_repaired(V, F0, V2, F2, 3.0, st)


@pytest.mark.parametrize("pull", [20.0, 60.0])
def test_sharp_boundary_spike(pull):
    """A boundary vertex of valence 4 dragged far out: the boundary angle there is below the
    threshold, so no triangulation of the fan helps — the spike must be collapsed along the
    boundary."""
    V0, F0 = _grid(8)
    v = 3 * 8  # on the side y = 0
    V = V0.copy()
    V[v] += np.array([0.0, -pull / 7, 0.02])
    assert np.degrees(Q.corner_angles(V, F0)).min() < 0.5
    st = {}
    V2, F2, changed = repair_small_angles(V, F0, 3.0, stats=st)
    assert changed and st["collapses"] >= 1
    _assert_repaired(V, F0, V2, F2, 3.0, st)


def test_flat_ear_cap_on_the_boundary():
    """A corner ear flattened into a cap: all three vertices and two edges on the boundary."""
    V0, F0 = _grid(8)
    corner = int(np.flatnonzero(M.valence(F0) == 2)[0])
    a, c = (x for x in F0[(F0 == corner).any(axis=1)][0] if x != corner)
    V = V0.copy()
    mid = 0.5 * (V0[a] + V0[c])
    V[corner] = mid + 0.01 * (V0[corner] - mid)
    st = {}
    V2, F2, changed = repair_small_angles(V, F0, 5.0, stats=st)
    assert changed and st["flips"] == 1 and st["collapses"] == 0
    _assert_repaired(V0, F0, V2, F2, 5.0, st)


def test_boundary_loop_never_below_three_edges():
    """A needle along an edge of a triangular hole cannot be collapsed; the loop survives."""
    V0, F0 = _icosphere(2, noise=0.005)
    hole = 7
    F = np.delete(F0, hole, axis=0)
    a, b, _ = F0[hole]
    V = V0.copy()
    V[a] = V[b] + 0.01 * (V[a] - V[b])
    st = {}
    V2, F2, _ = repair_small_angles(V, F, 5.0, stats=st)
    loops = M.boundary_loops(F2)
    assert len(loops) == 1 and len(loops[0]) >= 3
    assert M.is_consistently_oriented(F2) and len(M.nonmanifold_edges(F2)) == 0
    assert M.genus(F2).tolist() == [0]


def test_isolated_bad_triangle_is_left_alone():
    """A single needle triangle has no valid operation (it would change the topology)."""
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, 0.001, 0]])
    F = np.array([[0, 1, 2]])
    st = {}
    V2, F2, changed = repair_small_angles(V, F, 5.0, stats=st)
    assert not changed and V2 is V and F2 is F and st["remaining"] == 1


def test_degenerate_face_with_coincident_vertices():
    V0, F0 = _icosphere(3, noise=0.005)
    V = V0.copy()
    a, b = M.unique_edges(F0)[0][10]
    V[a] = V[b]  # zero-length edge: two zero-area faces
    V2, F2, changed = repair_small_angles(V, F0, 5.0)
    assert changed and len(F2) == len(F0) - 2
    _assert_repaired(V0, F0, V2, F2, 5.0)


def test_cap_in_a_folded_corner_is_fixed_by_moving_its_apex():
    """A closed 8-face polyhedron (a tetrahedron a, b, d, p with two of its faces split at q and r)
    whose face (a, p, b) is a cap: p lies by the midpoint of ab. No flip or collapse is valid: the
    flip of ab would make the edge pd, which exists; collapsing p into a or b breaks the link
    condition (three common neighbours); p has valence 5. This is how the flow's steps fold a thin
    fin of a scan. The repair moves one vertex of the cap towards the centre of its one-ring (b here:
    moving p would fold the cap onto abd): one vertex moves, by less than its mean edge length, the
    connectivity stays, no face turns over (the volume keeps its sign), no fold is added, and the
    minimum angle clears the threshold."""
    from pipeline.geometry.remeshing.small_angles import folded_pairs

    V = np.array([[-1.0, 0, 0], [1, 0, 0], [0, -0.6, -1], [0.05, -0.02, 0],
                  [-0.32, -0.47, -0.18], [0.36, -0.47, -0.18]])
    F = np.array([[0, 3, 1], [0, 1, 2], [0, 2, 4], [2, 3, 4], [3, 0, 4], [1, 3, 5], [3, 2, 5], [2, 1, 5]])
    assert np.degrees(Q.corner_angles(V, F)[0]).min() < 1.5
    st = {}
    V2, F2, changed = repair_small_angles(V, F, 3.0, stats=st)
    assert changed and st["moves"] == 1 and st["flips"] + st["collapses"] + st["removals"] == 0
    assert st["remaining"] == 0 and np.degrees(Q.corner_angles(V2, F2)).min() >= 3.0
    assert np.array_equal(F2, F)
    moved = np.flatnonzero(np.linalg.norm(V2 - V, axis=1) > 0)
    assert len(moved) == 1 and moved[0] in F[0]
    v = int(moved[0])
    ring = np.unique(F[(F == v).any(axis=1)])
    ring = ring[ring != v]
    assert np.linalg.norm(V2[v] - V[v]) < np.linalg.norm(V[ring] - V[v], axis=1).mean()

    def volume(X):
        return float(np.einsum("ij,ij->i", X[F[:, 0]], np.cross(X[F[:, 1]], X[F[:, 2]])).sum()) / 6.0

    assert volume(V) > 0 and volume(V2) > 0
    assert (folded_pairs(F2, Q.face_normals_unnormalized(V2, F2))
            <= folded_pairs(F, Q.face_normals_unnormalized(V, F)))


def _folds_between(V, F, faces) -> int:
    """Folded pairs (:data:`FOLD_DEG`) among the faces ``faces`` of ``(V, F)``."""
    from pipeline.geometry.remeshing.small_angles import folded_pairs

    return folded_pairs(F[faces], Q.face_normals_unnormalized(V, F[faces]))


def test_caps_in_jittered_folded_corners_are_opened_without_new_folds_between_sound_faces():
    """The polyhedron of the test above with every vertex jittered (0.4) and p put back by the line
    ab (0.003): 300 such corners, many folded onto themselves. Where the repair moves vertices and
    nothing else, the connectivity stays, the minimum angle clears the threshold or the face is
    reported as remaining, and no two faces that were above the threshold fold onto each other
    where they did not (the cap itself may then fold against a neighbour: its old normal meant
    nothing). Moves without the one-ring rule occur (the folded cases)."""
    V0 = np.array([[-1.0, 0, 0], [1, 0, 0], [0, -0.6, -1], [0.05, -0.02, 0],
                   [-0.32, -0.47, -0.18], [0.36, -0.47, -0.18]])
    F = np.array([[0, 3, 1], [0, 1, 2], [0, 2, 4], [2, 3, 4], [3, 0, 4], [1, 3, 5], [3, 2, 5], [2, 1, 5]])
    relaxed = moved = 0
    for seed in range(300):
        rng = np.random.default_rng(seed)
        V = V0 + rng.normal(scale=0.4, size=V0.shape)
        t = 0.2 + 0.6 * rng.random()
        V[3] = (1 - t) * V[0] + t * V[1] + rng.normal(scale=0.003, size=3)
        sound = np.flatnonzero(np.degrees(Q.corner_angles(V, F)).min(axis=1) >= 3.0)
        st = {}
        V2, F2, changed = repair_small_angles(V, F, 3.0, stats=st)
        if not changed or st["flips"] + st["collapses"] + st["removals"]:
            continue
        moved += 1
        relaxed += st["relaxed"] > 0
        assert np.array_equal(F2, F)
        assert st["remaining"] > 0 or np.degrees(Q.corner_angles(V2, F2)).min() >= 3.0
        assert _folds_between(V2, F2, sound) <= _folds_between(V, F, sound)
    assert moved >= 20 and relaxed >= 5


# --------------------------------------------------------------------------------- benchmark


if __name__ == "__main__":  # pragma: no cover - the no-op timings quoted in the module docstring
    import time

    for name in ("spot", "mountain"):
        V, F = read_obj_geometry(MESHES / f"{name}.obj")
        for label, fn in (("repair no-op", lambda: repair_small_angles(V, F, 3.0)),
                          ("corner_angles", lambda: Q.corner_angles(V, F))):
            ts = []
            for _ in range(200):
                t = time.perf_counter()
                fn()
                ts.append(time.perf_counter() - t)
            print(f"{name:9s} {len(F):6d} faces  {label:14s} median {np.median(ts) * 1e3:.3f} ms")


def _folded_edges(V, F) -> int:
    """Interior edges whose two faces turn by more than FOLD_DEG (as the develop metric counts them)."""
    from pipeline.geometry.developable.guard import interior_edge_faces
    from pipeline.geometry.remeshing.small_angles import FOLD_DEG

    N = Q.face_normals(V, F)
    ef = interior_edge_faces(F)
    return int(np.count_nonzero((N[ef[:, 0]] * N[ef[:, 1]]).sum(1) < np.cos(np.radians(FOLD_DEG))))


@pytest.mark.parametrize("seed", range(30))
def test_repairs_never_add_folds(seed):
    """A noisy sphere (vertices moved by ~0.4 edge lengths, already folded in places): the repair
    leaves no more folded edges than it found (before this rule, collapses added folds on seeds 14
    and 15: 6 -> 8, 10 -> 11), and the surface stays manifold, oriented and of its genus."""
    m = trimesh.creation.icosphere(3)
    rng = np.random.default_rng(seed)
    V = m.vertices + rng.normal(scale=0.04, size=m.vertices.shape)
    F = m.faces.astype(np.int64)
    st = {}
    V2, F2, _ = repair_small_angles(V, F, 10.0, stats=st)
    assert _folded_edges(V2, F2) <= _folded_edges(V, F)
    assert len(M.nonmanifold_edges(F2)) == 0 and M.is_consistently_oriented(F2)
    assert sorted(M.genus(F2, len(V2)).tolist()) == sorted(M.genus(F, len(V)).tolist())
    assert st["collapses"] + st["flips"] + st["removals"] > 0   # the noise leaves small angles to fix


def test_folded_pairs_counts_pairs_across_shared_edges():
    from pipeline.geometry.remeshing.small_angles import folded_pairs

    F = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6]])
    up, down = np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.2, -1.0])
    assert folded_pairs(F, np.array([up, down, down])) == 1   # the third face shares no edge
    assert folded_pairs(F, np.array([up, up, down])) == 0
