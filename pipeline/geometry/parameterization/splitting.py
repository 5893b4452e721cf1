"""Splitting a flattened piece in two along an extra cut: the piece's dual graph, the disk test and
the split between two witness faces (:func:`split_piece`)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

from pipeline.geometry.core.topology import (boundary_loops, connected_components, graph_components, halfedges,
                                             unique_edges)
from pipeline.geometry.parameterization.pieces import compact, interior_corner_pairs, split_vertices

__all__ = ["dual_graph", "is_disk", "split_piece"]


def dual_graph(V, F, faces) -> sp.csr_matrix:
    """Dual graph of the sub-mesh ``F[faces]``: ``(k, k)`` symmetric sparse matrix (k = len(faces),
    rows in the order of ``faces``) with an entry for every pair of faces sharing an interior edge,
    weighted by the distance of their 3-D centroids ``‖c_f − c_g‖`` (+1e-300, so no weight is an
    explicit zero for ``scipy.sparse.csgraph``)."""
    Fs = F[faces]
    E, fe = unique_edges(Fs)
    c0, c1, _ = interior_corner_pairs(fe)
    g0, g1 = c0 // 3, c1 // 3
    cen = V[Fs].mean(axis=1)
    w = np.linalg.norm(cen[g0] - cen[g1], axis=1) + 1e-300
    k = len(faces)
    G = sp.coo_matrix((np.r_[w, w], (np.r_[g0, g1], np.r_[g1, g0])), shape=(k, k)).tocsr()
    return G


def is_disk(F_part) -> bool:
    """Whether the faces ``F_part`` (m,3) (over any vertex numbering) form one topological disk:
    connected, Euler characteristic χ = V − E + F = 1 and one boundary loop. A pinched vertex (two
    boundary edges leaving it) is split into its fans first, so a pinch counts as separate."""
    Fc, _ = compact(F_part, int(F_part.max()) + 1)
    n = int(Fc.max()) + 1
    E, fe = unique_edges(Fc)
    cnt = np.bincount(fe.ravel(), minlength=len(E))
    hs, _ = halfedges(Fc)
    out = np.bincount(hs.ravel()[cnt[fe.ravel()] == 1], minlength=n)
    if out.max(initial=0) > 1:      # a pinch: separate it and count again
        Fc, _ = split_vertices(Fc, np.zeros(len(E), dtype=bool), E, fe)
        n = int(Fc.max()) + 1
        E, fe = unique_edges(Fc)
    if n - len(E) + len(Fc) != 1:
        return False
    count, _, _ = connected_components(Fc, n)
    if count != 1:
        return False
    return len(boundary_loops(Fc)) == 1


def split_piece(V, F, piece_faces, seeds, min_faces: int = 20, graph=None) -> np.ndarray | None:
    """Split the piece made of ``piece_faces`` (indices into F) into two topological disks separating
    the two seed faces: the parts are level sets ``D1 − D0 < t`` of the dual-graph distances from the
    seeds (3-D centroid metric); ``t = 0`` is the geodesic Voronoi split, other thresholds in
    ``(−d, d)`` (d the seeds' distance) are tried, most balanced first, when a part would be smaller
    than ``min_faces`` or not a disk. Stray components of a part go to the other part.

    Returns a boolean mask over ``piece_faces`` (True: the part of the second seed), or None.
    ``graph``: the dual graph of ``piece_faces`` (:func:`dual_graph`) when the caller has it.
    """
    piece_faces = np.asarray(piece_faces)
    order = np.argsort(piece_faces, kind="stable")
    s0, s1 = (int(order[np.searchsorted(piece_faces, int(f), sorter=order)]) for f in seeds)
    if s0 == s1:
        return None
    G = dual_graph(V, F, piece_faces) if graph is None else graph
    D = csgraph.dijkstra(G, directed=False, indices=[s0, s1])
    diff = D[1] - D[0]
    d = D[0, s1]
    if not np.isfinite(d):
        return None
    Fp = F[piece_faces]
    ts = np.linspace(-0.95 * d, 0.95 * d, 39)
    # candidate thresholds, most balanced first (t = 0 wins ties)
    sizes = np.array([(diff < t).sum() for t in ts])
    order = np.lexsort((np.abs(ts), np.abs(sizes - len(piece_faces) / 2)))
    tried = set()
    for t in ts[order]:
        side = _clean_sides(G, diff < t, s0, s1)
        if side is None:
            continue
        key = side.tobytes()
        if key in tried:
            continue
        tried.add(key)
        if min(side.sum(), (~side).sum()) < min_faces:
            continue
        if is_disk(Fp[side]) and is_disk(Fp[~side]):
            return side
    return None


def _clean_sides(G, side, s0, s1):
    """Keep, for each part, the component holding its seed; the rest goes to the other part
    (components of the dual graph restricted to the part: its edges with both ends inside)."""
    side = side.copy()
    if side[s0] or not side[s1]:
        return None
    Gc = G.tocoo()
    r, c, n = Gc.row, Gc.col, G.shape[0]
    for _ in range(4):
        changed = False
        for val, seed in ((False, s0), (True, s1)):
            sel = side == val
            if not sel.any():
                return None
            keep = sel[r] & sel[c]
            _, lab = graph_components(n, np.stack([r[keep], c[keep]], axis=1))
            inside = lab[sel]
            if inside.min() != inside.max():
                main = lab[seed] if sel[seed] else np.bincount(inside).argmax()
                side[sel & (lab != main)] = not val
                changed = True
        if not changed:
            return side
    return side
