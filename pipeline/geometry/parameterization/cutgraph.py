"""Cut graphs: cut a triangle mesh into topological disks through prescribed terminal vertices.

Thesis §7.3.3 cuts the developed surface through every seam vertex (energy above ε) "via the method
of Erickson and Har-Peled".  The cut graph here joins every seam vertex and every boundary loop and
opens every handle:

1. :func:`steiner_tree` — Mehlhorn's 2-approximation of the Steiner tree joining the terminals in an
   edge metric ``w``: one multi-source Dijkstra (``scipy.sparse.csgraph``) gives every vertex its
   nearest terminal; every edge whose endpoints have different nearest terminals proposes the
   terminal-graph edge ``d(u) + w(u,v) + d(v)``; the minimum spanning tree of that terminal graph is
   expanded back into mesh paths and non-terminal leaves are pruned.  A *super-terminal* (all vertices
   of one boundary loop) is a terminal group: all its vertices are sources at distance 0, so the tree
   reaches each hole once.
2. :func:`homotopy_loops` — for genus ``g > 0`` the greedy system of ``2g`` loops (tree–cotree,
   Erickson–Whittlesey): a shortest-path forest ``P`` grown from everything already cut (tree,
   boundary), a *maximum* spanning forest of the dual graph over the remaining interior edges weighted
   by the length of the loop each edge closes, and the exactly ``2g`` leftover edges, each closing one
   loop ``e ∪ path(u) ∪ path(v)``.
3. :func:`cut_mesh` — materialise the cut: the corners around each vertex fall into wedges separated
   by cut and boundary edges; every wedge becomes its own vertex.  Faces keep their order.

:func:`cut_graph` runs all three per connected component at once (Dijkstra and spanning forests do
not cross components), adds a minimal cut to closed genus-0 components with fewer than two
terminals, and returns the edge mask.  :func:`disk_topology` is the check: χ = 1 and one boundary
loop per component.

No Python loop runs over edges; the loops that exist run over boundary loops or along the paths of
the cut (total work bounded by the cut's size).  Nothing here imports a stage.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from pipeline.errors import DegenerateMeshError
from pipeline.geometry.core.topology import (
    as_faces,
    boundary_loop_count,
    boundary_loops,
    connected_components,
    edge_faces,
    euler_characteristic,
    genus,
    graph_components,
    unique_edges,
)

__all__ = [
    "edge_weights",
    "crease_weights",
    "edge_graph",
    "edge_index",
    "steiner_tree",
    "prune_leaves",
    "homotopy_loops",
    "CutGraph",
    "cut_graph",
    "cut_mesh",
    "disk_topology",
]


# ---------------------------------------------------------------------------------------------
# metric and graph helpers
# ---------------------------------------------------------------------------------------------


def edge_weights(V, E, ruling=None, a: float = 1.0, b: float = 1.0) -> np.ndarray:
    """Cut cost of each edge: ``w = a·|e| + b·|e|·(1 − ½((ê·r_u)² + (ê·r_v)²))``.

    The scale-free variant of the thesis's ``length + |r × ê|`` (§7.3.3, with (7.5)'s ruling
    direction ``r``): both terms are lengths, and ``1 − (ê·r)² = |r × ê|²`` for unit ``r``.  Rulings
    are line fields (sign-free), so the squared alignment is averaged over the two endpoints instead
    of averaging the directions (which could cancel).  A zero or missing ruling counts as no
    alignment (``b`` then only rescales the length).  Weights are floored at ``1e-12`` × the mean
    edge length so that zero-length edges keep the graph connected for ``csgraph``.
    """
    V = np.asarray(V, dtype=np.float64)
    E = np.asarray(E, dtype=np.int64).reshape(-1, 2)
    d = V[E[:, 1]] - V[E[:, 0]]
    L = np.linalg.norm(d, axis=1)
    if len(E) == 0:
        return L
    w = a * L
    if b != 0:
        if ruling is None:
            align = np.zeros(len(E))
        else:
            R = np.asarray(ruling, dtype=np.float64)
            Rn = np.linalg.norm(R, axis=1, keepdims=True)
            R = np.where(Rn > 0, R / np.where(Rn > 0, Rn, 1.0), 0.0)
            eh = d / np.where(L > 0, L, 1.0)[:, None]
            cu = np.einsum("ij,ij->i", eh, R[E[:, 0]])
            cv = np.einsum("ij,ij->i", eh, R[E[:, 1]])
            align = 0.5 * (cu * cu + cv * cv)
        w = w + b * L * np.clip(1.0 - align, 0.0, 1.0)
    floor = 1e-12 * max(float(L.mean()), 1e-300)
    return np.maximum(w, floor)


def crease_weights(w, bend, crease_deg: float, crease_cost: float) -> np.ndarray:
    """Edge costs ``w`` times ``crease_cost`` on the creases, the edges whose |dihedral| ``bend`` (rad,
    per edge) exceeds ``crease_deg`` degrees: ``w_e · (crease_cost if |θ_e| > crease_deg else 1)``.

    A cut along a crease needs no score line, and the creases are where a developed surface gathers its
    curvature (its cones lie on them), so a cut that prefers them is both shorter to score and runs along
    the surface's own fold lines. ``crease_cost = 1`` leaves ``w`` unchanged.
    """
    w = np.asarray(w, dtype=np.float64)
    if crease_cost == 1.0:
        return w
    crease = np.abs(np.asarray(bend, dtype=np.float64)) > np.radians(crease_deg)
    return np.where(crease, w * crease_cost, w)


def edge_graph(n: int, E, w) -> sp.csr_matrix:
    """Symmetric ``(n, n)`` sparse adjacency with edge weights ``w`` (for ``scipy.sparse.csgraph``)."""
    E = np.asarray(E, dtype=np.int64).reshape(-1, 2)
    w = np.asarray(w, dtype=np.float64)
    rows = np.concatenate([E[:, 0], E[:, 1]])
    cols = np.concatenate([E[:, 1], E[:, 0]])
    return sp.csr_matrix((np.concatenate([w, w]), (rows, cols)), shape=(n, n))


def edge_index(E, n: int, u, v) -> np.ndarray:
    """Index in the sorted unique edge list ``E`` of each undirected pair ``(u[i], v[i])``.

    Raises ``ValueError`` if a pair is not an edge of ``E``.
    """
    E = np.asarray(E, dtype=np.int64).reshape(-1, 2)
    u, v = np.asarray(u, dtype=np.int64), np.asarray(v, dtype=np.int64)
    keys = E[:, 0] * n + E[:, 1]
    q = np.minimum(u, v) * n + np.maximum(u, v)
    pos = np.searchsorted(keys, q)
    pos = np.minimum(pos, max(len(keys) - 1, 0))
    if len(q) and (len(keys) == 0 or np.any(keys[pos] != q)):
        raise ValueError("edge_index: some vertex pairs are not edges of the mesh")
    return pos.astype(np.int64)


def _group_argmax(keys: tuple, groups: np.ndarray, ngroups: int, mask: np.ndarray) -> np.ndarray:
    """Per group, the index maximising the lexicographic ``keys`` (first key most significant)
    among ``mask``-ed entries; ties go to the smallest index; ``-1`` for empty groups."""
    idx = np.flatnonzero(mask & (groups >= 0))
    out = np.full(ngroups, -1, dtype=np.int64)
    if len(idx) == 0:
        return out
    sort_keys = [-idx] + [np.asarray(k)[idx] for k in reversed(keys)] + [groups[idx]]
    order = idx[np.lexsort(sort_keys)]
    g = groups[order]
    last = np.r_[g[1:] != g[:-1], True]
    out[g[last]] = order[last]
    return out


def _walk_paths(starts, pred: np.ndarray, marked: np.ndarray) -> list[int]:
    """Follow predecessor pointers from each start until a root (``pred < 0``) or a vertex already
    ``marked``; marks the visited vertices and returns the child vertex of every new edge
    ``(child, pred[child])``.  A loop over path vertices (bounded by the size of the cut)."""
    pred_l = pred.tolist() if isinstance(pred, np.ndarray) else pred
    children: list[int] = []
    for s in starts:
        v = int(s)
        while not marked[v]:
            marked[v] = True
            p = pred_l[v]
            if p < 0:
                break
            children.append(v)
            v = p
    return children


# ---------------------------------------------------------------------------------------------
# Steiner tree (Mehlhorn)
# ---------------------------------------------------------------------------------------------


def prune_leaves(n: int, E, mask, keep) -> np.ndarray:
    """Repeatedly drop edges of ``mask`` hanging from a degree-1 vertex that is not in ``keep``.

    Vectorised passes (one per layer of dangling edges).  Returns a new boolean edge mask.
    """
    E = np.asarray(E, dtype=np.int64).reshape(-1, 2)
    mask = np.array(mask, dtype=bool, copy=True)
    keep = np.asarray(keep, dtype=bool)
    while True:
        idx = np.flatnonzero(mask)
        if len(idx) == 0:
            return mask
        deg = np.bincount(E[idx].ravel(), minlength=n)
        leaf = (deg == 1) & ~keep
        drop = idx[leaf[E[idx, 0]] | leaf[E[idx, 1]]]
        if len(drop) == 0:
            return mask
        mask[drop] = False


def steiner_tree(n: int, E, w, terminal_group, graph: sp.csr_matrix | None = None) -> np.ndarray:
    """Mehlhorn's Steiner-tree approximation over terminal groups; boolean mask over the edges ``E``.

    * ``terminal_group (n,) int64``: ``-1`` for ordinary vertices, else the id of the terminal the
      vertex belongs to; several vertices with the same id form one super-terminal (a boundary loop:
      reaching any of its vertices reaches the terminal).
    * One multi-source Dijkstra from all terminal vertices (``min_only``) assigns every vertex its
      nearest source; edges joining vertices of different groups give terminal-graph edges of cost
      ``d(u) + w(u,v) + d(v)`` (cheapest per group pair), whose minimum spanning forest is expanded
      into the bridging edges plus the two shortest paths back to the sources; non-terminal leaves
      are pruned.  Within 2(1 − 1/ℓ) of the optimal Steiner tree (ℓ = leaves).

    Different connected components give different trees (a spanning forest); a component with one
    terminal group gets no edges.
    """
    E = np.asarray(E, dtype=np.int64).reshape(-1, 2)
    group = np.asarray(terminal_group, dtype=np.int64)
    ne = len(E)
    mask = np.zeros(ne, dtype=bool)
    src_v = np.flatnonzero(group >= 0)
    if len(src_v) == 0 or ne == 0:
        return mask
    G = edge_graph(n, E, w) if graph is None else graph
    dist, pred, source = csgraph.dijkstra(G, directed=False, indices=src_v, min_only=True,
                                          return_predecessors=True)
    reach = source >= 0
    gv = np.where(reach, group[np.where(reach, source, 0)], -1)
    u, v = E[:, 0], E[:, 1]
    bridge = reach[u] & reach[v] & (gv[u] != gv[v])
    bi = np.flatnonzero(bridge)
    if len(bi) == 0:
        return mask
    cost = dist[u[bi]] + np.asarray(w, dtype=np.float64)[bi] + dist[v[bi]]
    # cheapest edge per group pair
    _, gid = np.unique(gv[gv >= 0], return_inverse=True)  # compact group ids
    compact = np.full(n, -1, dtype=np.int64)
    compact[gv >= 0] = gid
    ga, gb = compact[u[bi]], compact[v[bi]]
    lo, hi = np.minimum(ga, gb), np.maximum(ga, gb)
    k = int(gid.max()) + 1
    key = lo * k + hi
    order = np.lexsort((bi, cost, key))
    ukey, first = np.unique(key[order], return_index=True)
    best = order[first]
    c = cost[best]
    scale = float(c.max()) if len(c) else 1.0
    # csgraph ignores explicit zeros: shift into [1, 2] (monotone, so the MST is unchanged)
    T = csgraph.minimum_spanning_tree(
        sp.csr_matrix((1.0 + c / scale, (lo[best], hi[best])), shape=(k, k))).tocoo()
    tkey = np.minimum(T.row, T.col).astype(np.int64) * k + np.maximum(T.row, T.col)
    chosen = bi[best[np.searchsorted(ukey, tkey)]]
    mask[chosen] = True
    marked = np.zeros(n, dtype=bool)
    children = _walk_paths(np.concatenate([u[chosen], v[chosen]]), pred, marked)
    if children:
        ch = np.asarray(children, dtype=np.int64)
        mask[edge_index(E, n, ch, pred[ch])] = True
    return prune_leaves(n, E, mask, group >= 0)


# ---------------------------------------------------------------------------------------------
# greedy system of loops (tree–cotree)
# ---------------------------------------------------------------------------------------------


def homotopy_loops(n: int, F, E, face_edge, efaces, w, cut, sources,
                   graph: sp.csr_matrix | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Greedy system of loops that, added to the cut, leaves every component a disk.

    * ``cut (ne,) bool``: edges already cut (the Steiner tree); ``sources (n,) bool``: vertices
      already on the cut or the boundary (and one root per closed component without any) — the roots
      of the shortest-path forest ``P``.
    * Dual graph: faces, joined across interior edges that are neither cut nor in ``P``, weighted by
      the length ``d(u) + w(u,v) + d(v)`` of the loop the edge would close; its *maximum* spanning
      forest is the cotree.  The leftover edges (``2g`` per component of genus ``g``) each close the
      loop ``e ∪ path_P(u) ∪ path_P(v)``: the shortest loops of the tree–cotree decomposition.

    Returns ``(loop_mask (ne,) bool, leftover (k,) int64 edge indices)``.
    """
    F = as_faces(F)
    E = np.asarray(E, dtype=np.int64).reshape(-1, 2)
    w = np.asarray(w, dtype=np.float64)
    m, ne = len(F), len(E)
    loops = np.zeros(ne, dtype=bool)
    src = np.flatnonzero(sources)
    if len(src) == 0 or ne == 0:
        return loops, np.zeros(0, dtype=np.int64)
    G = edge_graph(n, E, w) if graph is None else graph
    dist, pred = csgraph.dijkstra(G, directed=False, indices=src, min_only=True,
                                  return_predecessors=True)[:2]
    inP = np.zeros(ne, dtype=bool)
    ch = np.flatnonzero(pred >= 0)
    inP[edge_index(E, n, ch, pred[ch])] = True
    interior = (efaces[:, 0] >= 0) & (efaces[:, 1] >= 0)
    cand = np.flatnonzero(interior & ~np.asarray(cut, dtype=bool) & ~inP)
    if len(cand) == 0:
        return loops, np.zeros(0, dtype=np.int64)
    f0, f1 = efaces[cand, 0], efaces[cand, 1]
    length = dist[E[cand, 0]] + w[cand] + dist[E[cand, 1]]
    if not np.all(np.isfinite(length)):
        raise DegenerateMeshError("homotopy_loops: a component has no root vertex; pass one source per component")
    lo, hi = np.minimum(f0, f1), np.maximum(f0, f1)
    key = lo * m + hi
    # two faces sharing several edges: one dual edge per pair (the longest loop), others left over
    order = np.lexsort((cand, -length, key))
    ukey, first = np.unique(key[order], return_index=True)
    rep = order[first]
    Lmax = float(length.max())
    weight = 2.0 - length[rep] / Lmax if Lmax > 0 else np.ones(len(rep))  # in [1, 2]: max tree of L
    T = csgraph.minimum_spanning_tree(sp.csr_matrix((weight, (lo[rep], hi[rep])), shape=(m, m))).tocoo()
    tkey = np.minimum(T.row, T.col).astype(np.int64) * m + np.maximum(T.row, T.col)
    in_tree = np.zeros(len(cand), dtype=bool)
    in_tree[rep[np.searchsorted(ukey, tkey)]] = True
    left = cand[~in_tree]
    if len(left) == 0:
        return loops, left
    loops[left] = True
    marked = np.zeros(n, dtype=bool)
    children = _walk_paths(np.concatenate([E[left, 0], E[left, 1]]), pred, marked)
    if children:
        c = np.asarray(children, dtype=np.int64)
        loops[edge_index(E, n, c, pred[c])] = True
    return loops, left.astype(np.int64)


# ---------------------------------------------------------------------------------------------
# the whole cut graph
# ---------------------------------------------------------------------------------------------


class CutGraph(NamedTuple):
    """Result of :func:`cut_graph` (edges index the sorted unique edges of ``F``)."""

    E: np.ndarray            # (ne, 2) unique edges of the mesh
    cut: np.ndarray          # (ne,) bool: cut edges (tree ∪ loops)
    tree: np.ndarray         # (ne,) bool: the Steiner-tree part
    loops: np.ndarray        # (ne,) bool: the loop part (genus)
    terminals: np.ndarray    # (n,) bool: seam terminals plus the extra ones added to open closed spheres
    extra_terminals: np.ndarray  # indices of the added terminals (minimal cuts of closed genus-0 parts)
    roots: np.ndarray        # indices of roots chosen for closed components of genus > 0 without terminals
    genus: np.ndarray        # (components,) genus of each component
    component: np.ndarray    # (n,) component of each vertex (-1 unreferenced)


def cut_graph(V, F, seams, w=None, score=None, *, ruling=None, a: float = 1.0, b: float = 1.0) -> CutGraph:
    """Cut graph through the seam vertices that leaves every connected component a disk.

    * ``seams (n,) bool``: terminal vertices (boundary vertices among them are ignored: each
      boundary loop is one super-terminal anyway).
    * ``w (ne,)``: edge costs over ``unique_edges(F)``; default :func:`edge_weights` with
      ``ruling``, ``a``, ``b``.
    * ``score (n,)`` or a tuple of such arrays (lexicographic): how "cut-worthy" a vertex is, used
      only where terminals must be invented — a closed genus-0 component with fewer than two seam
      vertices gets the path between its best vertex (or its one seam vertex) and the best vertex
      among those at least half its graph radius away; a closed component of genus > 0 without
      seams roots its loops at its best vertex.  Default: vertex index order (lowest first).

    Components are handled independently but in one pass (Dijkstra and spanning forests stay within
    components).  Raises :class:`DegenerateMeshError` if the number of loops found differs from
    ``2g`` in some component (non-manifold or non-orientable input).
    """
    V = np.asarray(V, dtype=np.float64)
    F = as_faces(F)
    n = len(V)
    E, fe = unique_edges(F)
    ef = edge_faces(F, (E, fe))
    if w is None:
        w = edge_weights(V, E, ruling, a, b)
    w = np.asarray(w, dtype=np.float64)
    if score is None:
        score = (np.zeros(n),)
    elif isinstance(score, np.ndarray):
        score = (score,)
    score = tuple(np.asarray(s, dtype=np.float64) for s in score)
    ncomp, vl, _ = connected_components(F, n)
    g = genus(F, n) if ncomp else np.zeros(0, dtype=np.int64)
    loops_b = boundary_loops(F)
    group = np.full(n, -1, dtype=np.int64)
    bmask = np.zeros(n, dtype=bool)
    for i, lp in enumerate(loops_b):  # loop over boundary loops
        group[lp] = i
        bmask[lp] = True
    seams = np.asarray(seams, dtype=bool).copy()
    if len(seams) != n:
        raise ValueError(f"cut_graph: seams has {len(seams)} entries for {n} vertices")
    seams &= ~bmask & (vl >= 0)
    seam_idx = np.flatnonzero(seams)
    group[seam_idx] = len(loops_b) + np.arange(len(seam_idx))
    G = edge_graph(n, E, w)

    # minimal cut for closed genus-0 components with < 2 seam vertices
    nloops = np.bincount(vl[[lp[0] for lp in loops_b]], minlength=ncomp) if loops_b else np.zeros(ncomp, int)
    nseam = np.bincount(vl[seam_idx], minlength=ncomp)
    need = (nloops == 0) & (g == 0) & (nseam < 2)
    extra = np.zeros(0, dtype=np.int64)
    if np.any(need):
        used = vl >= 0
        in_need = used & need[np.maximum(vl, 0)]
        s1 = _group_argmax(score, vl, ncomp, in_need)
        one = need & (nseam == 1)
        if np.any(one):
            s1[one] = _group_argmax((np.zeros(n),), vl, ncomp, in_need & seams)[one]
        first = s1[need]
        d = csgraph.dijkstra(G, directed=False, indices=first, min_only=True)
        dmax = np.zeros(ncomp)
        fin = in_need & np.isfinite(d)
        np.maximum.at(dmax, vl[fin], d[fin])
        far = fin & (d >= 0.5 * dmax[np.maximum(vl, 0)]) & (d > 0)
        s2 = _group_argmax(score, vl, ncomp, far)
        new = [s1[need & (nseam == 0)], s2[need]]
        extra = np.concatenate(new).astype(np.int64)
        extra = extra[extra >= 0]
        group[extra] = group.max() + 1 + np.arange(len(extra))
    terminals = seams.copy()
    terminals[extra] = True

    tree = steiner_tree(n, E, w, group, graph=G)

    sources = group >= 0
    sources[E[tree].ravel()] = True
    has_src = np.bincount(vl[sources & (vl >= 0)], minlength=ncomp) > 0
    need_root = (~has_src) & (g > 0)
    roots = np.zeros(0, dtype=np.int64)
    if np.any(need_root):
        r = _group_argmax(score, vl, ncomp, (vl >= 0) & need_root[np.maximum(vl, 0)])
        roots = r[need_root].astype(np.int64)
        sources[roots] = True
    loops, left = homotopy_loops(n, F, E, fe, ef, w, tree, sources, graph=G)
    count = np.bincount(vl[E[left, 0]], minlength=ncomp) if len(left) else np.zeros(ncomp, dtype=np.int64)
    if ncomp and not np.array_equal(count, 2 * np.maximum(g, 0)):
        bad = int(np.flatnonzero(count != 2 * g)[0])
        raise DegenerateMeshError(
            f"cut graph: component {bad} has genus {int(g[bad])} but {int(count[bad])} homotopy loops "
            "were found; the mesh is probably non-manifold or non-orientable — repair it first.")
    # a closed sphere cut along a single edge would be a disk whose two boundary edges join the same
    # two vertices — not representable by faces alone (the copies would glue back): add one more edge
    cnt = np.bincount(vl[E[tree | loops, 0]], minlength=ncomp)
    for c in np.flatnonzero((cnt == 1) & (nloops == 0) & (g == 0)):  # loop over such components (rare)
        e = np.flatnonzero(tree & (vl[E[:, 0]] == c))[0]
        end = E[e, 1]
        inc = np.flatnonzero(((E[:, 0] == end) | (E[:, 1] == end)) & ~tree)
        tree[inc[np.argmin(w[inc])]] = True
    return CutGraph(E=E, cut=tree | loops, tree=tree, loops=loops, terminals=terminals,
                    extra_terminals=extra, roots=roots, genus=g, component=vl)


# ---------------------------------------------------------------------------------------------
# materialising the cut
# ---------------------------------------------------------------------------------------------


def cut_mesh(F, cut, E=None, face_edge=None, efaces=None) -> tuple[np.ndarray, np.ndarray]:
    """Duplicate vertices along the cut edges.

    ``cut`` is a boolean mask over ``unique_edges(F)`` (or an ``(c, 2)`` array of vertex pairs).
    The corners around a vertex are joined across every interior edge that is not cut; each
    connected group of corners (a wedge) becomes one new vertex.  New vertices are numbered by
    (source vertex, first corner), so an uncut mesh keeps its numbering (minus unreferenced
    vertices).

    Returns ``(F_cut (m,3) int64, source_vertex (n_cut,) int64)``: face ``f`` of the result is face
    ``f`` of ``F`` with its corners re-pointed; ``source_vertex[i]`` is the original vertex copied by
    new vertex ``i``.
    """
    F = as_faces(F)
    m = len(F)
    if m == 0:
        return F.copy(), np.zeros(0, dtype=np.int64)
    if E is None or face_edge is None:
        E, face_edge = unique_edges(F)
    if efaces is None:
        efaces = edge_faces(F, (E, face_edge))
    n = int(F.max()) + 1
    cut = np.asarray(cut)
    if cut.dtype != bool:
        pairs = cut.reshape(-1, 2)
        cm = np.zeros(len(E), dtype=bool)
        cm[edge_index(E, n, pairs[:, 0], pairs[:, 1])] = True
        cut = cm
    keep = np.flatnonzero((efaces[:, 0] >= 0) & (efaces[:, 1] >= 0) & ~cut)
    f0, f1 = efaces[keep, 0], efaces[keep, 1]
    rows, cols = [], []
    for end in (0, 1):
        x = E[keep, end]
        c0 = 3 * f0 + np.argmax(F[f0] == x[:, None], axis=1)
        c1 = 3 * f1 + np.argmax(F[f1] == x[:, None], axis=1)
        rows.append(c0)
        cols.append(c1)
    nlab, lab = graph_components(3 * m, np.stack([np.concatenate(rows), np.concatenate(cols)], axis=1))
    corner_vertex = F.ravel()
    first = np.full(nlab, 3 * m, dtype=np.int64)
    np.minimum.at(first, lab, np.arange(3 * m, dtype=np.int64))
    src = corner_vertex[first]
    order = np.lexsort((first, src))
    rank = np.empty(nlab, dtype=np.int64)
    rank[order] = np.arange(nlab, dtype=np.int64)
    return rank[lab].reshape(m, 3), src[order].astype(np.int64)


def disk_topology(F, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per connected component of ``F``: ``(euler_characteristic, boundary_loop_count)``.

    A topological disk has ``(1, 1)``.
    """
    F = as_faces(F)
    return euler_characteristic(F, n), boundary_loop_count(F, n)
