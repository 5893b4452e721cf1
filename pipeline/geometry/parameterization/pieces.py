"""Pieces of a cut mesh: which faces form each disk piece, its boundary loop and which boundary
edges are the two copies of one cut edge (:class:`PieceLayout`, :func:`partner_table`), and the
vertex-level edits of a cut mesh — duplicating vertices along cut edges (:func:`split_vertices`),
merging vertex pairs (:func:`weld_pairs`) and dropping unreferenced vertices (:func:`compact`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.geometry.core.topology import boundary_loops, connected_components, graph_components, unique_edges

__all__ = ["PieceLayout", "piece_layout", "interior_corner_pairs", "split_vertices", "compact", "weld_pairs",
           "partner_table"]


@dataclass
class PieceLayout:
    """Pieces of a cut mesh and their boundary loops, with the glued-edge groups.

    ``piece`` (m,) face -> piece; ``loops[p]`` the ordered boundary loop of piece ``p`` (surface on
    the left); ``bedges`` (nb,2) directed boundary edges, piece by piece in loop order
    (``offsets[p]:offsets[p+1]``); ``bpiece`` (nb,); ``group`` (nb,) glue-group id (the two copies of
    a cut edge share one id, every other edge its own); ``partner`` (nb,) row of the other copy or −1.
    """

    piece: np.ndarray
    loops: list
    bedges: np.ndarray
    offsets: np.ndarray
    bpiece: np.ndarray
    group: np.ndarray
    partner: np.ndarray
    n_pieces: int = 0
    info: dict = field(default_factory=dict)


def piece_layout(F, n: int, source=None) -> PieceLayout:
    """Pieces, loops and glue groups of a cut mesh ``F`` (``n`` vertices); ``source`` (n,) maps each
    vertex to the uncut vertex it copies (None: no glued edges). Raises ValueError unless every piece
    has exactly one boundary loop."""
    F = np.asarray(F, dtype=np.int64)
    count, vlab, flab = connected_components(F, n)
    loops = boundary_loops(F)
    by_piece: list = [None] * count
    for L in loops:
        p = int(vlab[L[0]])
        if by_piece[p] is not None:
            raise ValueError(f"piece {p} has more than one boundary loop: it is not a topological disk")
        by_piece[p] = L
    missing = [p for p in range(count) if by_piece[p] is None]
    if missing:
        raise ValueError(f"piece {missing[0]} has no boundary (closed surface): cut it to a disk first")
    sizes = np.fromiter(map(len, by_piece), dtype=np.int64, count=count)
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    a = np.concatenate(by_piece) if count else np.zeros(0, np.int64)
    nxt = np.arange(1, len(a) + 1)                 # each loop's next vertex, the last one back to its first
    nxt[offsets[1:] - 1] = offsets[:-1]
    b = a[nxt]
    bedges = np.stack([a, b], axis=1)
    bpiece = np.repeat(np.arange(count), sizes)
    src = np.arange(n) if source is None else np.asarray(source, dtype=np.int64)
    sa, sb = src[a], src[b]
    key = np.minimum(sa, sb) * (int(src.max()) + 1 if len(src) else 1) + np.maximum(sa, sb)
    _, group, cnt = np.unique(key, return_inverse=True, return_counts=True)
    group = group.ravel()
    partner = np.full(len(a), -1, dtype=np.int64)
    order = np.argsort(group, kind="stable")
    gs = group[order]
    same = np.flatnonzero((gs[1:] == gs[:-1]) & (cnt[gs[1:]] == 2))
    partner[order[same]] = order[same + 1]
    partner[order[same + 1]] = order[same]
    if source is None:
        group = np.arange(len(a))
        partner[:] = -1
    else:
        # groups of more than two copies (should not happen) are not glued
        lone = cnt[group] != 2
        if lone.any():
            group = group.copy()
            group[lone] = group.max() + 1 + np.arange(lone.sum())
            _, group = np.unique(group, return_inverse=True)
    return PieceLayout(piece=flab, loops=by_piece, bedges=bedges, offsets=offsets, bpiece=bpiece,
                       group=np.asarray(group, dtype=np.int64), partner=partner, n_pieces=count)


def interior_corner_pairs(fe: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The two face corners (flat index face·3 + corner, the corner opposite the edge) of every edge
    used by exactly two faces, from ``fe`` (m,3) = unique-edge id of each corner's opposite edge:
    ``(c0, c1, edge)``."""
    flat = fe.ravel()
    order = np.argsort(flat, kind="stable")
    fs = flat[order]
    first = np.flatnonzero(np.r_[True, fs[1:] != fs[:-1]])
    cnt = np.diff(np.r_[first, len(fs)])
    two = first[cnt == 2]
    return order[two], order[two + 1], fs[two]


def split_vertices(F, cut_edges_mask: np.ndarray, E=None, fe=None) -> tuple[np.ndarray, np.ndarray]:
    """Duplicate vertices along the unique edges marked in ``cut_edges_mask`` (over ``unique_edges(F)``).

    Corner-based: two corners of a vertex stay one vertex when their faces share a non-cut edge
    through it. Returns ``(F_new, parent)`` with ``parent[v_new]`` the old vertex. New vertices are
    numbered by (old vertex, first corner), so the result is deterministic. Non-manifold (bowtie)
    vertices are split into their fans as a side effect.
    """
    F = np.asarray(F, dtype=np.int64)
    m = len(F)
    if E is None or fe is None:
        E, fe = unique_edges(F)
    c0, c1, edge = interior_corner_pairs(fe)
    keep = ~np.asarray(cut_edges_mask, dtype=bool)[edge]
    c0, c1 = c0[keep], c1[keep]                              # flat corner indices (face*3 + corner)
    f0, i0 = np.divmod(c0, 3)
    f1, i1 = np.divmod(c1, 3)
    s0, d0 = 3 * f0 + (i0 + 1) % 3, 3 * f0 + (i0 + 2) % 3
    s1, d1 = 3 * f1 + (i1 + 1) % 3, 3 * f1 + (i1 + 2) % 3
    Fr = F.ravel()
    # consistent orientation: s0 == d1 and d0 == s1 as vertices; otherwise pair equal vertices
    same_dir = Fr[s0] == Fr[s1]
    a0, a1 = s0, np.where(same_dir, s1, d1)
    b0, b1 = d0, np.where(same_dir, d1, s1)
    rows = np.concatenate([a0, b0])
    cols = np.concatenate([a1, b1])
    _, lab = graph_components(3 * m, np.stack([rows, cols], axis=1))
    # deterministic numbering: by (old vertex, smallest corner)
    nlab = lab.max() + 1 if len(lab) else 0
    minc = np.full(nlab, 3 * m, dtype=np.int64)
    np.minimum.at(minc, lab, np.arange(3 * m))
    parent_of_lab = Fr[minc]
    rank = np.lexsort((minc, parent_of_lab))
    newid = np.empty(nlab, dtype=np.int64)
    newid[rank] = np.arange(nlab)
    return newid[lab].reshape(m, 3), parent_of_lab[rank]


def compact(F, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Drop unreferenced vertices: returns ``(F_new, kept_old_indices)``."""
    used = np.zeros(n, dtype=bool)
    used[np.asarray(F).ravel()] = True
    kept = np.flatnonzero(used)
    remap = np.full(n, -1, dtype=np.int64)
    remap[kept] = np.arange(len(kept))
    return remap[F], kept


def weld_pairs(F, n: int, pairs) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertex pairs (k,2): returns (F_new, kept) where kept[v_new] is an old representative."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    _, lab = graph_components(n, pairs)
    rep = np.full(lab.max() + 1, n, dtype=np.int64)
    np.minimum.at(rep, lab, np.arange(n))
    return compact(rep[lab][F], n)


def partner_table(lay: PieceLayout) -> np.ndarray:
    """``(nb,2) int64`` for every boundary row of ``lay``: ``(piece, edge index within that piece's
    loop)`` of the other copy of its glued edge, ``(−1, −1)`` for an original boundary edge."""
    rows = lay.partner
    local = np.arange(len(rows)) - lay.offsets[lay.bpiece]
    partner = np.full((len(rows), 2), -1, dtype=np.int64)
    g = rows >= 0
    partner[g, 0] = lay.bpiece[rows[g]]
    partner[g, 1] = local[rows[g]]
    return partner
