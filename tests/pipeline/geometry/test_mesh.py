"""Mesh topology, checked against libigl and against topological facts."""

from __future__ import annotations

import dataclasses

import igl
import numpy as np
import pytest

from pipeline.errors import DegenerateMeshError
from pipeline.geometry.core import topology as M
from pipeline.geometry.core.mesh import Mesh
from pipeline.geometry.core import quantities as Q
from tests.meshdata import MESHES, icosahedron, read_obj_geometry, torus


@pytest.fixture(scope="module")
def spot():
    return read_obj_geometry(MESHES / "spot.obj")


@pytest.fixture(scope="module")
def bunny():
    return read_obj_geometry(MESHES / "bunny.obj")


@pytest.fixture(scope="module")
def mountain():
    return read_obj_geometry(MESHES / "mountain.obj")


def grid(n=6):
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    V = np.stack([i.ravel(), j.ravel(), np.zeros(n * n)], 1).astype(float)
    a, b = i[:-1, :-1].ravel(), j[:-1, :-1].ravel()
    k = lambda x, y: x * n + y  # noqa: E731
    F = np.concatenate([np.stack([k(a, b), k(a + 1, b), k(a + 1, b + 1)], 1),
                        np.stack([k(a, b), k(a + 1, b + 1), k(a, b + 1)], 1)])
    return V, F.astype(np.int64)


def annulus(n=10):
    """Flat ring: two boundary loops, inner and outer, genus 0."""
    t = 2 * np.pi * np.arange(n) / n
    V = np.concatenate([np.stack([np.cos(t), np.sin(t), 0 * t], 1),
                        np.stack([2 * np.cos(t), 2 * np.sin(t), 0 * t], 1)])
    k = np.arange(n)
    k1 = (k + 1) % n
    F = np.concatenate([np.stack([k, n + k, n + k1], 1), np.stack([k, n + k1, k1], 1)])
    return V, F


def mobius(n=12):
    t = 2 * np.pi * np.arange(n) / n
    c = np.stack([np.cos(t), np.sin(t), 0 * t], 1)
    w = np.cos(t / 2)[:, None] * c + np.sin(t / 2)[:, None] * np.array([0, 0, 1.0])
    V = np.concatenate([c + 0.3 * w, c - 0.3 * w])  # top k, bottom n + k
    F = []
    for k in range(n):
        a, b = k, n + k
        if k < n - 1:
            c2, d = k + 1, n + k + 1
        else:  # half twist: top of ring n is bottom of ring 0
            c2, d = n, 0
        F += [[a, b, c2], [b, d, c2]]
    return V, np.asarray(F, dtype=np.int64)


def bowtie():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [-1, 0, 0], [-1, -1, 0]])
    return V, np.array([[0, 1, 2], [0, 3, 4]])


def fin():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1]])
    return V, np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])


# ----------------------------------------------------------------------------- edges


def test_unique_edges_match_libigl_and_face_edge_convention(spot):
    V, F = spot
    E, fe = M.unique_edges(F)
    assert E.dtype == np.int64 and fe.shape == F.shape
    assert np.all(E[:, 0] < E[:, 1])
    ref = np.unique(np.sort(igl.edges(F), axis=1), axis=0)
    assert np.array_equal(E, ref)
    for i in range(3):
        a, b = F[:, (i + 1) % 3], F[:, (i + 2) % 3]
        assert np.array_equal(E[fe[:, i]], np.stack([np.minimum(a, b), np.maximum(a, b)], 1))
    assert len(E) == 3 * len(F) // 2  # closed manifold


def test_edge_faces_orientation_and_boundary(mountain):
    V, F = mountain
    E, fe = M.unique_edges(F)
    EF = M.edge_faces(F)
    faces, corners = M.edge_face_corners(F)
    assert np.array_equal(EF, faces)
    for col, (s, t) in enumerate([(0, 1), (1, 0)]):
        ok = EF[:, col] >= 0
        f, c = EF[ok, col], corners[ok, col]
        # the corner is opposite the edge and the face traverses it in the stated direction
        assert np.array_equal(fe[f, c], np.flatnonzero(ok))
        assert np.array_equal(F[f, (c + 1) % 3], E[ok, s])
        assert np.array_equal(F[f, (c + 2) % 3], E[ok, t])
    nb = np.sum((EF < 0).any(axis=1))
    assert nb == len(M.boundary_edges(F)) == 636
    assert not np.any((EF < 0).all(axis=1))
    # every interior edge in libigl's unique edge map has two faces
    cnt = M.edge_face_count(F)
    assert np.array_equal(cnt == 1, (EF < 0).any(axis=1))


def test_nonmanifold_edges_fin():
    V, F = fin()
    bad = M.nonmanifold_edges(F)
    E, _ = M.unique_edges(F)
    assert E[bad].tolist() == [[0, 1]]
    with pytest.raises(DegenerateMeshError):
        M.edge_faces(F)
    assert len(M.nonmanifold_edges(icosahedron()[1])) == 0


# ----------------------------------------------------------------------------- boundary


def test_boundary_vertex_mask_matches_libigl(bunny):
    V, F = bunny
    mask = M.boundary_vertex_mask(F, len(V))
    assert mask.shape == (len(V),)
    ref = np.asarray(igl.is_border_vertex(F), dtype=bool)
    ref = np.concatenate([ref, np.zeros(len(V) - len(ref), bool)])
    assert np.array_equal(mask, ref)


def _same_cycle(a, b):
    if len(a) != len(b):
        return False
    k = int(np.flatnonzero(b == a[0])[0]) if np.any(b == a[0]) else -1
    return k >= 0 and np.array_equal(np.roll(b, -k), a)


def test_boundary_loops_match_libigl_and_face_orientation(bunny, mountain):
    V, F = mountain
    loops = M.boundary_loops(F)
    assert len(loops) == 1 and len(loops[0]) == 636
    assert _same_cycle(loops[0], np.asarray(igl.boundary_loop(F)))
    V, F = bunny
    loops = M.boundary_loops(F)
    assert [len(lp) for lp in loops] == [80, 42, 40, 39, 22]
    ref = [np.asarray(lp) for lp in igl.boundary_loop_all(F)]
    assert sorted(len(r) for r in ref) == sorted(len(lp) for lp in loops)
    for lp in loops:
        assert any(_same_cycle(lp, r) for r in ref)
    # consecutive loop vertices are half-edges of faces (surface on the left)
    he = set(map(tuple, M.boundary_edges(F).tolist()))
    for lp in loops:
        assert all((a, b) in he for a, b in zip(lp, np.roll(lp, -1)))


def test_boundary_loop_order_is_the_same_by_pointer_jumping_and_by_walking():
    """Loops of many pieces, of equal and of different lengths (the bunny's holes, its faces as
    single-triangle pieces with shuffled vertex numbers): the vectorised loops come longest first,
    ties by smallest start vertex, exactly as the one-vertex-at-a-time walk sorted by that key."""
    V, F = read_obj_geometry(MESHES / "bunny.obj")
    m = len(F)
    rng = np.random.default_rng(0)
    shattered = rng.permutation(3 * m)[np.arange(3 * m).reshape(m, 3)]
    for faces in (F, shattered, np.concatenate([F, shattered[:500] + F.max() + 1])):
        B = M.boundary_edges(faces)
        fast = M._loops_by_pointer_jumping(B)
        slow = M._walk_boundary(B)
        slow.sort(key=lambda a: (-len(a), int(a[0])))
        assert len(fast) == len(slow) > 0
        assert all(np.array_equal(x, y) for x, y in zip(fast, slow))
        lengths = [len(x) for x in fast]
        assert lengths == sorted(lengths, reverse=True)
        assert all(x.dtype == np.int64 and x[0] == x.min() for x in fast)


def test_annulus_boundary_loops_directions():
    V, F = annulus(10)
    loops = M.boundary_loops(F)
    assert [len(lp) for lp in loops] == [10, 10]
    # outer loop runs counter-clockwise (seen from +z, the face normal side), inner clockwise
    for lp in loops:
        P = V[lp]
        signed = 0.5 * np.sum(P[:, 0] * np.roll(P[:, 1], -1) - np.roll(P[:, 0], -1) * P[:, 1])
        outer = np.linalg.norm(P[0]) > 1.5
        assert (signed > 0) == outer
    assert M.genus(F, len(V)).tolist() == [0]
    assert M.euler_characteristic(F, len(V)).tolist() == [0]


def test_closed_mesh_has_no_boundary(spot):
    V, F = spot
    assert M.boundary_loops(F) == []
    assert len(M.boundary_edges(F)) == 0
    assert not M.boundary_vertex_mask(F, len(V)).any()


# ----------------------------------------------------------------------------- stars


def _check_stars(V, F):
    n = len(V)
    ptr, sf, sv = M.vertex_stars(F, n)
    assert ptr.shape == (n + 1,) and ptr[0] == 0 and ptr[-1] == 3 * len(F)
    corners = M.star_corners(F, M.VertexStars(ptr, sf, sv))
    bmask = M.boundary_vertex_mask(F, n)
    bset = set(map(tuple, M.boundary_edges(F).tolist()))
    vt = igl.vertex_triangle_adjacency(F, n)
    for v in range(n):
        fs, vs, cs = sf[ptr[v]:ptr[v + 1]], sv[ptr[v]:ptr[v + 1]], corners[ptr[v]:ptr[v + 1]]
        assert np.all(F[fs, cs] == v)
        assert np.array_equal(F[fs, (cs + 1) % 3], vs)
        assert np.array_equal(np.sort(fs), np.sort(vt[0][vt[1][v]:vt[1][v + 1]]))
        # counter-clockwise: the previous vertex of face k is the next vertex of face k+1
        prev = F[fs, (cs + 2) % 3]
        assert np.array_equal(prev[:-1], vs[1:])
        if bmask[v]:
            assert (v, vs[0]) in bset and (prev[-1], v) in bset
        elif len(fs):
            assert prev[-1] == vs[0]  # cyclic
    return ptr, sf, sv


def test_vertex_stars_cyclic_ccw_spot(spot):
    V, F = spot
    _check_stars(V, F)


def test_vertex_stars_boundary_grid_and_annulus():
    for V, F in (grid(6), annulus(8), torus(6, 5)):
        _check_stars(V, F)


def test_vertex_stars_ccw_about_normal():
    # on the icosahedron the neighbours turn counter-clockwise about the outward normal
    V, F = icosahedron()
    ptr, sf, sv = M.vertex_stars(F, len(V))
    for v in range(len(V)):
        ring = V[sv[ptr[v]:ptr[v + 1]]] - V[v]
        turn = np.cross(ring, np.roll(ring, -1, axis=0)) @ V[v]
        assert np.all(turn > 0)


def test_valence_and_bowtie():
    V, F = icosahedron()
    assert np.all(M.valence(F, len(V)) == 5)
    assert np.array_equal(M.valence(F, len(V)), np.bincount(igl.edges(F).ravel()))
    assert len(M.nonmanifold_vertices(F, len(V))) == 0
    V, F = bowtie()
    assert M.nonmanifold_vertices(F, len(V)).tolist() == [0]
    assert M.vertex_fan_count(F, len(V)).tolist() == [2, 1, 1, 1, 1]
    ptr, sf, sv = M.vertex_stars(F, len(V))
    assert sorted(sf[ptr[0]:ptr[1]].tolist()) == [0, 1]
    # bowtie made of two cones sharing their apex on a closed surface
    V1, F1 = icosahedron()
    F2 = np.concatenate([F1, F1 + 12])
    F2[F2 == 12] = 0  # glue vertex 12 (first of the second copy) onto vertex 0
    assert M.nonmanifold_vertices(F2, 24).tolist() == [0]


# ----------------------------------------------------------------------------- components


def test_components_euler_genus():
    Vi, Fi = icosahedron()
    Vt, Ft = torus()
    V = np.concatenate([Vi, Vt + 10, [[99.0, 0, 0]]])
    F = np.concatenate([Fi, Ft + 12])
    n = len(V)
    c, vl, fl = M.connected_components(F, n)
    assert c == 2
    assert np.all(vl[:12] == 0) and np.all(vl[12:-1] == 1) and vl[-1] == -1
    assert np.all(fl[:20] == 0) and np.all(fl[20:] == 1)
    assert M.euler_characteristic(F, n).tolist() == [2, 0]
    assert M.genus(F, n).tolist() == [0, 1]
    # permuting faces renumbers components by first face
    c2, _, fl2 = M.connected_components(F[::-1], n)
    assert c2 == 2 and fl2[0] == 0 and fl2[-1] == 1
    # agreement with libigl's vertex components
    lab = np.asarray(igl.vertex_components(F))[: n - 1]
    assert len(np.unique(lab)) == 2 and np.array_equal(lab == lab[0], vl[:-1] == 0)


def test_real_mesh_topology(spot, bunny, mountain):
    V, F = spot
    assert M.genus(F, len(V)).tolist() == [0] and M.euler_characteristic(F, len(V)).tolist() == [2]
    V, F = bunny
    assert M.genus(F, len(V)).tolist() == [0]
    assert M.boundary_loop_count(F, len(V)).tolist() == [5]
    V, F = mountain
    assert M.genus(F, len(V)).tolist() == [0]
    assert len(M.boundary_loops(F)) == 1


# ----------------------------------------------------------------------------- orientation


def test_orientation_repair_random_flips(spot):
    V, F = spot
    assert M.is_consistently_oriented(F)
    rng = np.random.default_rng(0)
    flip = rng.random(len(F)) < 0.3
    flip[0] = False
    Fb = F.copy()
    Fb[flip] = Fb[flip][:, ::-1]
    assert not M.is_consistently_oriented(Fb)
    Fo, ok = M.orient_consistently(Fb)
    assert ok and M.is_consistently_oriented(Fo)
    # face 0 kept, so the result is the original orientation (up to cyclic rotation per face)
    np.testing.assert_allclose(Q.face_normals(V, Fo), Q.face_normals(V, F), atol=1e-12)


def test_orientation_multiple_components_and_outward():
    Vi, Fi = icosahedron()
    Vt, Ft = torus()
    V = np.concatenate([Vi, Vt + 10])
    F = np.concatenate([Fi[:, ::-1], Ft + 12])  # sphere inside out
    Fb = F.copy()
    Fb[[3, 25, 40]] = Fb[[3, 25, 40]][:, ::-1]
    Fo, ok = M.orient_consistently(Fb)
    assert ok and M.is_consistently_oriented(Fo)
    Fout, flipped = M.orient_outward(V, Fo)
    assert flipped.tolist() == [0]
    np.testing.assert_allclose(Q.face_normals(V, Fout)[:20], Q.face_normals(Vi, Fi), atol=1e-12)
    assert np.all(Q.dihedral_angles(V, Fout)[: 30] > 0)


def test_mobius_not_orientable():
    V, F = mobius()
    assert len(M.boundary_loops(F)) == 1  # a Möbius strip has a single boundary curve
    _, ok = M.orient_consistently(F)
    assert not ok


# ----------------------------------------------------------------------------- Mesh class


def test_mesh_immutable_and_cached(spot):
    V, F = spot
    Vc = V.copy()
    m = Mesh(Vc, F)
    Vc[0] = 100.0  # caller's array is copied
    assert np.array_equal(m.V, V)
    with pytest.raises(ValueError):
        m.V[0, 0] = 1.0
    with pytest.raises(ValueError):
        m.F[0, 0] = 1
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.V = V
    assert m.areas is m.areas and m.stars is m.stars
    with pytest.raises(ValueError):
        m.areas[0] = 0.0
    assert m.n_vertices == 2930 and m.n_faces == 5856 and m.n_edges == 8784
    assert m.is_closed and m.genus.tolist() == [0] and m.boundary_loops == ()
    np.testing.assert_allclose(m.defect, Q.angle_defect(V, F))
    np.testing.assert_allclose(m.dihedrals, Q.dihedral_angles(V, F))
    np.testing.assert_allclose(m.angles, Q.corner_angles(V, F))
    np.testing.assert_allclose(m.vertex_areas, Q.vertex_areas(V, F))
    assert m.components[0] == 1
    assert m.bbox_diagonal == pytest.approx(np.linalg.norm(V.max(0) - V.min(0)))
    assert np.array_equal(m.edges, M.unique_edges(F)[0])
    assert m.edge_faces.shape == (m.n_edges, 2)
    assert m.valence.sum() == 2 * m.n_edges


def test_mesh_rejects_bad_indices():
    with pytest.raises(DegenerateMeshError):
        Mesh(np.zeros((3, 3)), [[0, 1, 3]])


def test_stars_with_unreferenced_vertex_and_fin_orientation_does_not_crash():
    V, F = icosahedron()
    V2 = np.concatenate([V, [[3.0, 3, 3]]])
    ptr, sf, sv = _check_stars(V2, F)
    assert ptr[-1] == ptr[-2]  # empty star for the unreferenced vertex
    assert M.vertex_fan_count(F, 13)[-1] == 0
    Vf, Ff = fin()
    Fo, ok = M.orient_consistently(Ff[[0, 2, 1]][:, ::-1])
    assert ok and M.nonmanifold_edges(Fo).tolist() == M.nonmanifold_edges(Ff).tolist()


def test_edge_faces_inconsistent_orientation_keeps_both_faces():
    V, F = icosahedron()
    Fb = F.copy()
    Fb[0] = Fb[0][::-1]
    EF = M.edge_faces(Fb)
    assert np.all(EF >= 0)  # still two faces per edge, no face lost
    assert np.array_equal(np.sort(np.bincount(EF.ravel())), np.full(20, 3))


def test_orient_two_faces_sharing_all_edges():
    # a "pillow" of two triangles (a, b, c) and (a, b, c): must flip one, not be fooled by
    # the three shared edges
    F = np.array([[0, 1, 2], [0, 1, 2]])
    Fo, ok = M.orient_consistently(F)
    assert ok and M.is_consistently_oriented(Fo)
    F = np.array([[0, 1, 2], [0, 2, 1]])
    Fo, ok = M.orient_consistently(F)
    assert ok and np.array_equal(Fo, F)


# ----------------------------------------------------------------------------- the fast paths (scale)


def fans_by_walking(F, n):
    """Fan count per vertex the slow way, for consistently oriented meshes: each corner joined to the
    corner of the same vertex whose outgoing edge is its incoming one reversed (union-find on the
    corners of each vertex)."""
    count = np.zeros(n, dtype=np.int64)
    corners: dict[int, list[int]] = {}
    for f, face in enumerate(np.asarray(F).tolist()):
        for i, v in enumerate(face):
            corners.setdefault(v, []).append(3 * f + i)
    Fl = np.asarray(F).tolist()
    for v, cs in corners.items():
        parent = {c: c for c in cs}

        def find(c):
            while parent[c] != c:
                c = parent[c]
            return c
        out = {}
        for c in cs:
            f, i = divmod(c, 3)
            out.setdefault((v, Fl[f][(i + 1) % 3]), []).append(c)   # the edge v -> next
        for c in cs:
            f, i = divmod(c, 3)
            b = Fl[f][(i + 2) % 3]                                 # incoming b -> v
            nxt = out.get((v, b), [])
            if len(nxt) == 1 and len(out.get((v, Fl[f][(i + 1) % 3]), [])) == 1:
                parent[find(c)] = find(nxt[0])
        count[v] = len({find(c) for c in cs})
    return count


def damaged(V, F, rng):
    """Meshes with flips, holes, bowties (two copies glued at a vertex), degenerate and duplicate faces."""
    out = [F]
    G = F.copy()
    flip = rng.random(len(G)) < 0.1
    G[flip] = G[flip][:, ::-1]
    out.append(G)
    out.append(F[rng.random(len(F)) > 0.2])
    glued = np.concatenate([F, np.where(F == 0, 0, F + len(V))])
    out.append(glued)
    out.append(np.concatenate([F, [[F[0, 0], F[0, 0], F[0, 1]]]]))
    out.append(np.concatenate([F, F[:3]]))
    return out


def test_fast_topology_matches_slow_oracles(spot):
    """unique_edges against np.unique, consistency against a set of half-edges, fan counts against
    walking, and every precomputed-argument variant against the plain call."""
    rng = np.random.default_rng(7)
    V0, F0 = icosahedron()
    V1, F1 = torus()
    V2, F2 = grid(7)
    cases = []
    for V, F in ((V0, F0), (V1, F1), (V2, F2), spot):
        n = 2 * len(V)
        cases += [(n, G) for G in damaged(V, F, rng)]
    for n, F in cases:
        E, fe = M.unique_edges(F)
        lo, hi = np.minimum(F[:, [1, 2, 0]], F[:, [2, 0, 1]]), np.maximum(F[:, [1, 2, 0]], F[:, [2, 0, 1]])
        key = (lo * n + hi).ravel()
        ukey, inv = np.unique(key, return_inverse=True)
        assert np.array_equal(E, np.stack([ukey // n, ukey % n], 1)) and np.array_equal(fe.ravel(), inv.ravel())
        half = list(zip(F[:, [1, 2, 0]].ravel().tolist(), F[:, [2, 0, 1]].ravel().tolist()))
        assert M.is_consistently_oriented(F) == (len(set(half)) == len(half))
        if len(F) < 3000 and M.is_consistently_oriented(F):    # (otherwise the path is the old one)
            assert np.array_equal(M.vertex_fan_count(F, n), fans_by_walking(F, n))
        edges = (E, fe)
        cc = M.connected_components(F, n)
        assert np.array_equal(M.nonmanifold_vertices(F, n, edges), M.nonmanifold_vertices(F, n))
        if len(M.nonmanifold_edges(F)) == 0:
            assert np.array_equal(M.genus(F, n, cc, edges), M.genus(F, n))
            assert np.array_equal(M.boundary_loop_count(F, n, cc, edges), M.boundary_loop_count(F, n))
            assert np.array_equal(M.euler_characteristic(F, n, cc, edges), M.euler_characteristic(F, n))
        assert [x.tolist() for x in M.boundary_loops(F, edges)] == [x.tolist() for x in M.boundary_loops(F)]


def test_fan_count_of_fans_sharing_a_vertex_in_every_way():
    """A vertex with one closed fan and one open fan, two closed fans, two open fans, and one fan that
    is a single face: counted as walking counts them."""
    V, F = icosahedron()
    top = F[np.any(F == 0, axis=1)]                  # the closed fan of vertex 0
    open_fan = top[1:]
    cases = [np.concatenate([F, np.where(F == 0, 0, F + 12)]),
             np.concatenate([F, np.where(open_fan == 0, 0, open_fan + 12)]),
             np.concatenate([open_fan, np.where(open_fan == 0, 0, open_fan + 12)]),
             np.concatenate([F, [[0, 30, 31]]])]
    for G in cases:
        assert np.array_equal(M.vertex_fan_count(G, 32), fans_by_walking(G, 32))
        assert M.vertex_fan_count(G, 32)[0] == 2


def test_vertex_rings_are_the_vertices_within_k_edges():
    """The pattern of ``vertex_rings(F, n, k)`` is the set of vertices at most k edges away (graph
    distance by breadth-first search), the vertex itself included."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import shortest_path

    from pipeline.geometry.core.topology import unique_edges, vertex_rings
    from tests import ruled_meshes as rm

    V, F = rm.random_cylinder(12, 6)
    n = len(V)
    E, _ = unique_edges(F)
    hops = shortest_path(csr_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(n, n)), directed=False,
                         unweighted=True)
    for k in (1, 2, 3):
        R = vertex_rings(F, n, k).toarray() != 0
        assert np.array_equal(R, hops <= k)
