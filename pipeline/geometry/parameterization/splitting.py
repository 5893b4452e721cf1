"""Splitting a flattened piece in two along an extra cut: the piece's dual graph, the disk test and
the split between two seed faces (:func:`split_piece`).

Two ways to choose the cut (:class:`SplitRule`):

* ``"mincut"`` (default): a minimum cut between the two seeds' sides in the piece's dual graph
  (:func:`min_cut_side`), inside a band around their geodesic Voronoi boundary — faces whose
  dual-graph distances from the seeds differ by at least ``band`` × the seeds' distance stay on the
  nearer seed's side — where crossing a primal edge costs its 3-D length, times ``crease_cost`` when
  the edge is a crease (|dihedral| above ``crease_deg``) or a seam of the cut stage welded inside the
  piece. The cut is short, and runs along creases where it can: a crease it follows is cut instead of
  scored, and is a smooth curve of the developed surface. Tried with the band, then half of it;
* ``"voronoi"`` (the fallback of the first): level sets ``D1 − D0 < t`` of the dual-graph distances
  from the seeds, most balanced threshold first (:func:`voronoi_side`).

Either way both parts are topological disks of at least ``min_faces`` faces, each holding its seed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

from pipeline.geometry.core.quantities import face_normals
from pipeline.geometry.core.topology import (boundary_loops, connected_components, graph_components, halfedges,
                                             unique_edges)
from pipeline.geometry.parameterization.pieces import compact, interior_corner_pairs, split_vertices

__all__ = ["SplitRule", "dual_graph", "dual_edges", "cut_costs", "is_disk", "min_cut_side", "voronoi_side",
           "split_piece"]


@dataclass(frozen=True)
class SplitRule:
    """How :func:`split_piece` chooses the cut: ``method`` ``"mincut"`` or ``"voronoi"`` (module
    docstring); for the min cut, ``crease_deg`` (an interior edge whose |dihedral| exceeds it is a
    crease), ``crease_cost`` (the factor on the length of a crease or welded seam edge, in (0, 1]) and
    ``band`` (in (0, 1): faces whose seed distances differ by at least band × the seeds' distance
    are fixed to the nearer seed's side)."""

    method: str = "mincut"
    crease_deg: float = 20.0
    crease_cost: float = 0.1
    band: float = 0.5


VORONOI = SplitRule(method="voronoi")
"""The level-set split only."""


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


def dual_edges(V, F, faces, seam_edges: Callable | None = None):
    """The interior edges of the sub-mesh ``F[faces]`` as dual edges: ``(g0, g1, length, bend, seam)``
    with ``g0, g1`` (k,) the two faces (positions in ``faces``), ``length`` (k,) the primal edge's 3-D
    length, ``bend`` (k,) the unsigned angle between the two face normals, arccos(n0 · n1) = |dihedral|,
    and ``seam`` (k,) bool whether ``seam_edges`` (a function of (k,2) vertex pairs, or None: none)
    calls the edge a seam."""
    Fs = F[faces]
    E, fe = unique_edges(Fs)
    c0, c1, e = interior_corner_pairs(fe)
    g0, g1 = c0 // 3, c1 // 3
    Ei = E[e]
    length = np.linalg.norm(V[Ei[:, 1]] - V[Ei[:, 0]], axis=1)
    N = face_normals(V, Fs)
    bend = np.arccos(np.clip(np.einsum("ij,ij->i", N[g0], N[g1]), -1.0, 1.0))
    seam = np.zeros(len(e), dtype=bool) if seam_edges is None else np.asarray(seam_edges(Ei), dtype=bool)
    return g0, g1, length, bend, seam


def cut_costs(length, bend, seam, rule: SplitRule) -> np.ndarray:
    """Cost of cutting each dual edge: ``length × (crease_cost if |dihedral| > crease_deg or seam else 1)``."""
    cheap = (bend > np.deg2rad(rule.crease_deg)) | seam
    return length * np.where(cheap, rule.crease_cost, 1.0)


def min_cut_side(g0, g1, cost, diff, band_width) -> np.ndarray | None:
    """The second seed's side of a minimum cut of the dual graph (k faces; dual edges ``g0, g1`` with
    cutting ``cost``) between the faces with ``diff ≤ −band_width`` (the second seed's, source) and
    those with ``diff ≥ band_width`` (the first seed's, sink), ``diff = D1 − D0`` the difference of the
    seeds' distances: min Σ_{cut dual edges} cost, the faces between free. Both fixed sets are
    contracted to one node each; capacities are the costs scaled to integers (their sum 10⁹, each at
    least 1) for :func:`scipy.sparse.csgraph.maximum_flow`; the side is the set reachable from the
    source in the residual graph. Returns a (k,) bool mask (True: the second seed's side), or None when
    a fixed set is empty."""
    k = len(diff)
    src, snk = diff <= -band_width, diff >= band_width
    if not src.any() or not snk.any():
        return None
    node = np.arange(k) + 2
    node[src], node[snk] = 0, 1
    a, b = node[g0], node[g1]
    keep = a != b
    a, b, c = a[keep], b[keep], np.asarray(cost, dtype=np.float64)[keep]
    if len(c) == 0:
        return None
    cap = np.maximum(np.rint(c * (1e9 / max(c.sum(), 1e-300))), 1).astype(np.int32)
    n = k + 2
    C = sp.coo_matrix((np.r_[cap, cap], (np.r_[a, b], np.r_[b, a])), shape=(n, n)).tocsr()
    C.sum_duplicates()
    flow = csgraph.maximum_flow(C, 0, 1).flow
    R = (C - flow).tocsr()
    R.data = (R.data > 0).astype(np.int8)
    R.eliminate_zeros()
    reach = csgraph.breadth_first_order(R, 0, directed=True, return_predecessors=False)
    on = np.zeros(n, dtype=bool)
    on[reach] = True
    return on[node]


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


def split_piece(V, F, piece_faces, seeds, min_faces: int = 20, graph=None, rule: SplitRule | None = None,
                seam_edges: Callable | None = None) -> np.ndarray | None:
    """Split the piece made of ``piece_faces`` (indices into F) into two topological disks of at least
    ``min_faces`` faces separating the two seed faces, by ``rule`` (default :class:`SplitRule`: the
    min cut (:func:`min_cut_side`) in a band of width ``band`` × d, then ``band`` / 2 × d, around the
    geodesic Voronoi boundary, d the seeds' distance; then the level sets of :func:`voronoi_side`).
    ``seam_edges``: a function telling which vertex pairs (k,2) are seams (costed like creases).

    Returns a boolean mask over ``piece_faces`` (True: the part of the second seed), or None.
    ``graph``: the dual graph of ``piece_faces`` (:func:`dual_graph`) when the caller has it.
    """
    rule = SplitRule() if rule is None else rule
    piece_faces = np.asarray(piece_faces)
    if len(piece_faces) < 2 * min_faces:     # no two parts of min_faces fit
        return None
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
    if rule.method == "mincut":
        g0, g1, length, bend, seam = dual_edges(V, F, piece_faces, seam_edges)
        cost = cut_costs(length, bend, seam, rule)
        for width in (rule.band * d, 0.5 * rule.band * d):
            side = min_cut_side(g0, g1, cost, diff, width)
            side = None if side is None else _clean_sides(G, side, s0, s1)
            if side is not None and _valid_split(Fp, side, min_faces):
                return side
    return voronoi_side(G, Fp, diff, d, s0, s1, min_faces)


def _valid_split(Fp, side, min_faces) -> bool:
    """Both parts of ``Fp`` split by ``side`` hold at least ``min_faces`` faces and are disks."""
    return min(side.sum(), (~side).sum()) >= min_faces and is_disk(Fp[side]) and is_disk(Fp[~side])


def voronoi_side(G, Fp, diff, d, s0, s1, min_faces) -> np.ndarray | None:
    """The level-set split of the piece ``Fp`` (dual graph ``G``): the second seed's part is
    ``D1 − D0 < t``; ``t = 0`` is the geodesic Voronoi split, other thresholds in ``(−0.95 d, 0.95 d)``
    (39 in all, d the seeds' distance) are tried, most balanced first, when a part would be smaller
    than ``min_faces`` or not a disk. Stray components of a part go to the other part. Returns the
    mask of the first that works, or None."""
    ts = np.linspace(-0.95 * d, 0.95 * d, 39)
    # candidate thresholds, most balanced first (t = 0 wins ties)
    sizes = np.searchsorted(np.sort(diff), ts, side="left")        # (diff < t).sum() per threshold
    order = np.lexsort((np.abs(ts), np.abs(sizes - len(Fp) / 2)))
    Gc = G.tocoo()
    pairs = (Gc.row, Gc.col)
    tried, seen = set(), set()
    for i in order.tolist():
        if sizes[i] in seen:           # the same count below a threshold: the same part, tried already
            continue
        seen.add(sizes[i])
        side = _clean_sides(G, diff < ts[i], s0, s1, pairs)
        if side is None:
            continue
        key = side.tobytes()
        if key in tried:
            continue
        tried.add(key)
        if _valid_split(Fp, side, min_faces):
            return side
    return None


def _clean_sides(G, side, s0, s1, pairs=None):
    """Keep, for each part, the component holding its seed; the rest goes to the other part
    (components of the dual graph restricted to the part: its edges with both ends inside).
    ``pairs``: ``(row, col)`` of ``G`` in COO form when the caller has them."""
    side = side.copy()
    if side[s0] or not side[s1]:
        return None
    if pairs is None:
        Gc = G.tocoo()
        pairs = (Gc.row, Gc.col)
    r, c = pairs
    n = G.shape[0]
    same = side[r] == side[c]
    if graph_components(n, np.stack([r[same], c[same]], axis=1))[0] == 2:
        return side                    # both parts connected already (the usual case)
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
