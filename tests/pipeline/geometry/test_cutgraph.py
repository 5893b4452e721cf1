"""cutgraph: Mehlhorn Steiner tree, tree–cotree loops, cut materialisation and the disk check."""

import networkx as nx
import numpy as np
import pytest
import scipy.sparse as sp
import trimesh
from scipy.sparse import csgraph

from tests.meshdata import icosahedron, torus
from pipeline.errors import DegenerateMeshError
from pipeline.geometry.parameterization.cutgraph import (crease_weights, cut_graph, cut_mesh, disk_topology, edge_graph,
                                                        edge_index, edge_weights, homotopy_loops, prune_leaves,
                                                        steiner_tree)
from pipeline.geometry.core.topology import boundary_loops, edge_faces, genus, unique_edges


def grid(nu=9, nv=7):
    V = np.array([[i, j, 0.0] for i in range(nu) for j in range(nv)], float)
    idx = lambda i, j: i * nv + j  # noqa: E731
    F = []
    for i in range(nu - 1):
        for j in range(nv - 1):
            F += [[idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)], [idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)]]
    return V, np.array(F, dtype=np.int64)


def is_forest(n, E):
    """A set of edges with no cycle: number of edges == vertices touched − components."""
    if len(E) == 0:
        return True
    verts = np.unique(E)
    G = sp.coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(n, n))
    ncomp = csgraph.connected_components(G, directed=False)[1][verts]
    return len(E) == len(verts) - len(np.unique(ncomp))


def test_edge_weights_prefer_ruling_direction():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 2, 0]], float)
    E = np.array([[0, 1], [0, 2]])
    R = np.array([[1, 0, 0], [-1, 0, 0], [1, 0, 0]], float)  # sign of a ruling does not matter
    w = edge_weights(V, E, R, a=1.0, b=1.0)
    assert np.allclose(w, [1.0, 4.0])  # aligned: a|e|; perpendicular: (a+b)|e|
    assert np.allclose(edge_weights(V * 10, E, R), 10 * w)  # scale-free: weights are lengths
    assert np.allclose(edge_weights(V, E, None, a=1.0, b=0.5), [1.5, 3.0])
    assert np.all(edge_weights(np.zeros((3, 3)), E, R) > 0)


def test_edge_index_and_prune():
    V, F = grid(4, 4)
    E, _ = unique_edges(F)
    i = edge_index(E, len(V), E[::-1, 1], E[::-1, 0])
    assert np.array_equal(i, np.arange(len(E))[::-1])
    with pytest.raises(ValueError):
        edge_index(E, len(V), [0], [15])
    # a path 0-1-2-3 along a grid column with terminals 0 and 2: the dangling edge 2-3 goes
    path = edge_index(E, len(V), [0, 1, 2], [1, 2, 3])
    mask = np.zeros(len(E), bool)
    mask[path] = True
    keep = np.zeros(len(V), bool)
    keep[[0, 2]] = True
    pruned = prune_leaves(len(V), E, mask, keep)
    assert set(np.flatnonzero(pruned)) == set(path[:2])


def test_steiner_tree_two_terminals_is_shortest_path():
    V, F = grid()
    E, _ = unique_edges(F)
    w = edge_weights(V, E, None, 1.0, 0.0)
    group = np.full(len(V), -1)
    group[[0, len(V) - 1]] = [0, 1]
    tree = steiner_tree(len(V), E, w, group)
    d = csgraph.dijkstra(edge_graph(len(V), E, w), indices=0)[len(V) - 1]
    assert np.isclose(w[tree].sum(), d)
    assert is_forest(len(V), E[tree])


def test_steiner_tree_within_metric_closure_mst_and_leaves_are_terminals():
    rng = np.random.default_rng(3)
    V, F = trimesh.creation.icosphere(subdivisions=3).vertices, trimesh.creation.icosphere(subdivisions=3).faces
    V, F = np.asarray(V), np.asarray(F, dtype=np.int64)
    E, _ = unique_edges(F)
    w = edge_weights(V, E, rng.standard_normal((len(V), 3)), 1.0, 1.0)
    term = rng.choice(len(V), 12, replace=False)
    group = np.full(len(V), -1)
    group[term] = np.arange(12)
    tree = steiner_tree(len(V), E, w, group)
    assert is_forest(len(V), E[tree])
    deg = np.bincount(E[tree].ravel(), minlength=len(V))
    assert set(np.flatnonzero(deg == 1)) <= set(term.tolist())
    touched = np.flatnonzero(deg > 0)
    assert set(term.tolist()) <= set(touched.tolist())
    lab = csgraph.connected_components(sp.coo_matrix((np.ones(tree.sum()), tuple(E[tree].T)),
                                                     shape=(len(V), len(V))), directed=False)[1]
    assert len(np.unique(lab[term])) == 1
    # Mehlhorn's bound: no heavier than the MST of the terminals' metric closure (≤ 2·optimum);
    # networkx's Mehlhorn approximation for comparison
    D = csgraph.dijkstra(edge_graph(len(V), E, w), indices=term)[:, term]
    mst = csgraph.minimum_spanning_tree(D).sum()
    assert w[tree].sum() <= mst + 1e-9
    Gx = nx.Graph()
    Gx.add_weighted_edges_from((int(a), int(b), float(c)) for (a, b), c in zip(E, w))
    T = nx.algorithms.approximation.steiner_tree(Gx, [int(t) for t in term], method="mehlhorn")
    assert w[tree].sum() <= 1.05 * T.size(weight="weight")


def test_super_terminal_reaches_a_boundary_loop_once():
    V, F = grid(12, 12)
    loop = boundary_loops(F)[0]
    E, _ = unique_edges(F)
    w = edge_weights(V, E)
    group = np.full(len(V), -1)
    group[loop] = 0
    centre = 6 * 12 + 6
    group[centre] = 1
    tree = steiner_tree(len(V), E, w, group)
    # the shortest way from the centre to the border: 5 unit steps, one path
    assert np.isclose(w[tree].sum(), 5.0 * 2.0) and tree.sum() == 5  # w = (a + b)|e| without rulings


def test_cut_mesh_of_uncut_mesh_is_identity_and_path_cut_opens_a_sphere():
    V, F = icosahedron()
    E, _ = unique_edges(F)
    Fc, src = cut_mesh(F, np.zeros(len(E), bool))
    assert np.array_equal(Fc, F) and np.array_equal(src, np.arange(len(V)))
    cut = np.zeros(len(E), bool)
    cut[edge_index(E, len(V), [0, 11], [11, 5])] = True  # a 2-edge path
    Fc, src = cut_mesh(F, cut)
    assert np.array_equal(src[Fc], F)
    assert len(src) == len(V) + 1  # the interior path vertex is duplicated
    chi, nb = disk_topology(Fc, len(src))
    assert chi.tolist() == [1] and nb.tolist() == [1]
    Fc2, src2 = cut_mesh(F, E[cut])  # vertex pairs work the same
    assert np.array_equal(Fc2, Fc) and np.array_equal(src2, src)


def test_homotopy_loops_open_a_torus():
    V, F = torus(16, 10)
    n = len(V)
    E, fe = unique_edges(F)
    ef = edge_faces(F, (E, fe))
    w = edge_weights(V, E)
    src = np.zeros(n, bool)
    src[0] = True
    loops, left = homotopy_loops(n, F, E, fe, ef, w, np.zeros(len(E), bool), src)
    assert len(left) == 2
    Fc, s = cut_mesh(F, loops)
    chi, nb = disk_topology(Fc, len(s))
    assert chi.tolist() == [1] and nb.tolist() == [1]
    # the greedy loops are the short ones: around the tube (~2πr) and around the hole (~2π(R-r))
    assert w[loops].sum() < 1.3 * 2 * (2 * np.pi * 0.7 + 2 * np.pi * 1.3)


def test_cut_graph_several_components_and_fallbacks():
    Vs, Fs, off = [], [], 0
    parts = [torus(12, 8), icosahedron(), grid(5, 5)]
    for k, (V, F) in enumerate(parts):
        Vs.append(V + [10.0 * k, 0, 0])
        Fs.append(F + off)
        off += len(V)
    V, F = np.concatenate(Vs), np.concatenate(Fs)
    cg = cut_graph(V, F, np.zeros(len(V), bool), score=np.arange(len(V), dtype=float))
    assert cg.genus.tolist() == [1, 0, 0]
    assert len(cg.extra_terminals) == 2 and len(cg.roots) == 1  # sphere opened, torus rooted
    Fc, src = cut_mesh(F, cg.cut, cg.E)
    chi, nb = disk_topology(Fc, len(src))
    assert chi.tolist() == [1, 1, 1] and nb.tolist() == [1, 1, 1]
    assert not cg.cut[np.isin(cg.E, np.arange(off - 25, off)).any(axis=1)].any()  # the sheet is not cut
    assert genus(Fc, len(src)).tolist() == [0, 0, 0]


def test_cut_graph_rejects_non_orientable_input():
    # a Möbius strip: one boundary loop, χ = 0 — no system of loops makes it a disk consistently
    nu, nv = 12, 3
    V, F = [], []
    for i in range(nu):
        t = 2 * np.pi * i / nu
        for j in range(nv):
            s = (j / (nv - 1) - 0.5) * 0.6
            V.append([(1 + s * np.cos(t / 2)) * np.cos(t), (1 + s * np.cos(t / 2)) * np.sin(t), s * np.sin(t / 2)])
    for i in range(nu):
        for j in range(nv - 1):
            a, d = i * nv + j, i * nv + j + 1
            if i + 1 < nu:
                b, c = (i + 1) * nv + j, (i + 1) * nv + j + 1
            else:  # the twist
                b, c = nv - 1 - j, nv - 2 - j
            F += [[a, b, c], [a, c, d]]
    V, F = np.asarray(V), np.asarray(F, dtype=np.int64)
    try:
        cg = cut_graph(V, F, np.zeros(len(V), bool))
    except DegenerateMeshError:
        return
    Fc, src = cut_mesh(F, cg.cut, cg.E)
    chi, nb = disk_topology(Fc, len(src))
    assert chi.tolist() == [1] and nb.tolist() == [1]  # if accepted, it must still be a disk


def test_two_adjacent_seams_on_a_sphere_still_give_a_disk():
    # the Steiner tree is one edge; cut along it alone the copies would glue back (both ends uncut)
    V, F = icosahedron()
    E, _ = unique_edges(F)
    seams = np.zeros(len(V), bool)
    seams[E[0]] = True
    cg = cut_graph(V, F, seams)
    assert cg.cut.sum() == 2 and cg.cut[0]
    Fc, src = cut_mesh(F, cg.cut, cg.E)
    chi, nb = disk_topology(Fc, len(src))
    assert chi.tolist() == [1] and nb.tolist() == [1]


def folded_grid(angle_deg=60.0):
    """The 21 × 11 grid folded by ``angle_deg`` along its diagonal i = j (a crease of exact dihedral
    ``angle_deg``, every other edge flat; lengths unchanged)."""
    V, F = grid(21, 11)
    up = V[:, 1] > V[:, 0]
    a = np.radians(angle_deg)
    t = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)  # the fold axis through the origin
    X = V[up]
    along = (X @ t)[:, None] * t
    perp = X - along
    V = V.copy()
    V[up] = along + np.cos(a) * perp + np.sin(a) * np.cross(t, perp)
    return V, F


def test_crease_weights_scale_only_the_creases():
    w = np.array([1.0, 2.0, 3.0, 4.0])
    bend = np.radians([5.0, -25.0, 19.9, 90.0])
    assert np.allclose(crease_weights(w, bend, 20.0, 0.1), [1.0, 0.2, 3.0, 0.4])
    assert np.array_equal(crease_weights(w, bend, 20.0, 1.0), w)


def test_cut_follows_a_crease_when_creases_are_cheap():
    """One seam vertex on the fold of a folded sheet, 5 edges from the nearest border across flat
    faces but 5 diagonals (7.07) from a corner along the crease: the plain metric cuts straight across
    the flat part, the crease metric along the crease (whose |dihedral| is the fold's 60°)."""
    from pipeline.geometry.core.quantities import dihedral_angles
    from pipeline.geometry.parameterization.seams import CutSettings, cut_developed

    V, F = folded_grid(60.0)
    n = len(V)
    E, fe = unique_edges(F)
    bend = np.degrees(np.abs(dihedral_angles(V, F, (E, fe))))
    assert np.isclose(bend.max(), 60.0) and np.sum(bend > 1) == 10  # the crease: 10 diagonals
    energy = np.zeros(n)
    energy[5 * 11 + 5] = 1.0                                         # vertex (5, 5), on the crease
    lengths = {}
    for cost in (1.0, 0.1):
        cut = cut_developed(V, F, energy, None, CutSettings("energy", 0.5, 0.0, None, 1.0, 0.0, 20.0, cost))
        on = bend[edge_index(E, n, cut.cut_edges[:, 0], cut.cut_edges[:, 1])] > 1
        lengths[cost] = np.linalg.norm(V[cut.cut_edges[:, 1]] - V[cut.cut_edges[:, 0]], axis=1).sum()
        assert on.all() if cost < 1 else not on.any()
    assert np.isclose(lengths[1.0], 5.0) and np.isclose(lengths[0.1], 5 * np.sqrt(2))
