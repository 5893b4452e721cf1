"""Changes of the cut made by the flatten stage, each on a :class:`~pipeline.geometry.parameterization.flatstate.CutState`.

* :func:`cut_cones` — interior vertices with a strong angle defect get a shortest cut to the boundary;
* :func:`extend_tips` — boundary vertices whose plane angle π − k̃ would exceed 2π (their two edges
  cross, a slit tip at a saddle) are cut through along the fan edge that halves their angle;
* :func:`zip_cracks` — slits whose two sides land on top of each other are welded shut (§7.3.3);
* :func:`merge_small` / :func:`merge_piece` / :func:`weld_between` — a piece is welded to a neighbour
  when the union is a disk;
* :func:`split_overlapping` — a piece covering some area twice is split between two faces that land
  on top of each other (:func:`pipeline.geometry.parameterization.splitting.split_piece`: a minimum
  cut, cheap along creases and along the cut stage's seams welded inside the piece
  (:meth:`CutState.seam_edge_mask`), or level sets of the seeds' distances);
* :func:`cut_stretch` — a piece whose largest stretch max(σ₁, 1/σ₂) exceeds a limit gets a shortest
  cut from its worst interior vertex to its boundary (a conformal map spreads the angle defect of an
  uncut cone as a scale factor e^u around it, and the cut takes it back to u = 0), or is split in two
  when the worst triangle has no interior vertex.

Every function returns how many changes it made; the edited faces are marked dirty in the state, so
the next :meth:`CutState.solve` re-flattens only the pieces that changed.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

from pipeline.geometry.parameterization.overlap import faces_containing, piece_overlap
from pipeline.geometry.parameterization.pieces import piece_layout, weld_pairs
from pipeline.geometry.parameterization.splitting import SplitRule, dual_graph, is_disk, split_piece
from pipeline.geometry.parameterization.flatstate import CutState
from pipeline.geometry.core.topology import boundary_vertex_mask, unique_edges
from pipeline.geometry.core.quantities import angle_defect, corner_angles, face_normals

__all__ = ["split_edges", "paths_to_boundary", "cut_cones", "extend_tips", "zip_cracks", "merge_small",
           "merge_piece", "glued_rows_between", "glued_pairs_between", "contiguous_runs", "glued_fold_deg", "weld_between", "overlap_seeds", "split_by_labels", "split_parts", "overlapping_pieces",
           "split_overlapping", "cut_stretch"]


def split_edges(state: CutState, pairs, E=None, fe=None) -> None:
    """Cut the state along the vertex pairs (undirected edges)."""
    n = len(state.origin)
    if E is None:
        E, fe = unique_edges(state.F)
    P = np.asarray(sorted(pairs), dtype=np.int64).reshape(-1, 2)
    key = np.minimum(P[:, 0], P[:, 1]) * n + np.maximum(P[:, 0], P[:, 1])
    state.split(np.isin(E[:, 0] * n + E[:, 1], key), E, fe)


def paths_to_boundary(V, F, bm, sources, face_mask=None) -> set:
    """Edges of shortest paths (3-D length) from each source vertex to the boundary, never running
    along the boundary; restricted to the faces in face_mask (all when None). The paths form a forest
    rooted on the boundary, so cutting along them keeps every piece a disk."""
    n = len(V)
    Fm = F if face_mask is None else F[face_mask]
    E, _ = unique_edges(Fm)
    E = E[~(bm[E[:, 0]] & bm[E[:, 1]])]
    w = np.linalg.norm(V[E[:, 1]] - V[E[:, 0]], axis=1)
    G = sp.coo_matrix((np.r_[w, w], (np.r_[E[:, 0], E[:, 1]], np.r_[E[:, 1], E[:, 0]])), shape=(n, n)).tocsr()
    roots = np.flatnonzero(bm & np.isin(np.arange(n), Fm.ravel()))
    if len(roots) == 0:
        return set()
    _, pred, _ = csgraph.dijkstra(G, directed=False, indices=roots, min_only=True, return_predecessors=True)
    cut = set()
    for v in np.asarray(sources).tolist():
        while not bm[v] and pred[v] >= 0:
            u = int(pred[v])
            cut.add((min(u, v), max(u, v)))
            v = u
    return cut


def cut_cones(state: CutState, tol: float) -> int:
    """Join every interior vertex with |K| > tol (K = 2π − Σθ, looked at in the pieces about to be
    re-solved only) to its nearest boundary vertex by an edge path and cut along it. Returns the
    number of cones cut."""
    V, F = state.V, state.F
    n = len(V)
    bm = boundary_vertex_mask(F, n)
    faces = state.pending()[state.layout.piece]          # the angle defects elsewhere did not change
    theta = corner_angles(V, F[faces])
    K = 2 * np.pi - np.bincount(F[faces].ravel(), weights=theta.ravel(), minlength=n)
    near = np.zeros(n, dtype=bool)
    near[F[faces].ravel()] = True
    cones = np.flatnonzero(near & ~bm & (np.abs(K) > tol))
    if len(cones) == 0:
        return 0
    cut = paths_to_boundary(V, F, bm, cones)
    if not cut:
        return 0
    split_edges(state, cut)
    return len(cones)


def _halving_edges(V, F, bad, nxt_of, prv_of, bm) -> set:
    """For each boundary vertex v in bad: the edge (v, x) to an interior fan vertex x whose angle from
    the edge v→next is closest to half of v's angle (walking the fan face by face)."""
    near = np.flatnonzero(np.isin(F, bad).any(axis=1))
    theta = np.zeros(F.shape)
    theta[near] = corner_angles(V, F[near])
    he = {}
    for f in near.tolist():
        i, j, k = F[f].tolist()
        he[(i, j)], he[(j, k)], he[(k, i)] = (f, 0), (f, 1), (f, 2)
    cut, used = set(), set()
    for v in bad.tolist():
        nxt, prv = nxt_of[v], prv_of[v]
        fans, total, cur = [], 0.0, nxt
        for _ in range(64):
            f, c = he[(v, cur)]               # face with edge v -> cur; c = slot of v in it
            x = int(F[f, (c + 2) % 3])
            total += theta[f, c]
            if x == prv:
                break
            fans.append((x, total))
            cur = x
        else:
            continue
        inner = [(abs(t - total / 2), x) for x, t in fans if not bm[x] and x not in used]
        if not inner:
            continue
        x = min(inner)[1]
        used.add(x)   # two extensions meeting at x would cut the piece in two
        cut.add((min(v, x), max(v, x)))
    return cut


def extend_tips(state: CutState, lo: float) -> int:
    """Cut through every boundary vertex whose raw target turning k̃ is below ``lo`` (plane angle above
    π − lo): extend the cut along the interior edge of its fan closest to halving its angle."""
    lay = state.layout
    a, b = lay.bedges[:, 0], lay.bedges[:, 1]
    bad = a[state.k_raw[a] < lo - 1e-12]
    if len(bad) == 0:
        return 0
    n = len(state.origin)
    bm = np.zeros(n, dtype=bool)
    bm[a] = True
    nxt_of = dict(zip(a.tolist(), b.tolist()))
    prv_of = dict(zip(b.tolist(), a.tolist()))
    cut = _halving_edges(state.V, state.F, bad, nxt_of, prv_of, bm)
    if not cut:
        return 0
    split_edges(state, cut)
    return len(cut)


# --------------------------------------------------------------------------- cracks


def _crack_welds(uv, lay, tol: float, angle_sum, angle_tol: float):
    """Vertex pairs to weld, zipping each slit from its tip: the tip's two edges are the copies of one
    cut edge, their far ends land within tol × edge length in the plane and the vertex that the weld
    makes interior has a 3-D angle sum within angle_tol (rad) of 2π; the zip walks on while that holds."""
    e, partner = lay.bedges, lay.partner
    pairs, used = [], set()
    for p in range(lay.n_pieces):
        lo, hi = int(lay.offsets[p]), int(lay.offsets[p + 1])
        m = hi - lo
        if m <= 4:
            continue
        rows = np.arange(lo, hi)
        nxt = np.r_[rows[1:], rows[:1]]
        tips = np.flatnonzero(partner[rows] == nxt)      # row r = (x→b), next = (b→y): a glued pair
        for t in tips.tolist():
            i, j = t, (t + 1) % m                          # local rows of the two copies
            inner_sum = angle_sum[e[lo + i, 1]]            # the vertex that becomes interior
            for _ in range(m // 2 - 2):
                r, q = lo + i, lo + j
                if partner[r] != q:
                    break
                x, y = int(e[r, 0]), int(e[q, 1])
                l = 0.5 * (np.linalg.norm(uv[e[r, 1]] - uv[x]) + np.linalg.norm(uv[y] - uv[e[q, 0]]))
                if abs(2 * np.pi - inner_sum) > angle_tol or np.linalg.norm(uv[x] - uv[y]) > tol * l:
                    break
                if {x, y} & used:
                    break
                pairs.append((x, y))
                used |= {x, y, int(e[r, 1])}
                inner_sum = angle_sum[x] + angle_sum[y]    # the welded x becomes the next tip
                i, j = (i - 1) % m, (j + 1) % m
    return pairs


def zip_cracks(state: CutState, tol: float, angle_tol: float, max_rounds: int = 10000) -> int:
    """Zip slits shut from their tips while the two sides land within tol (uv of the last solve)."""
    welded = 0
    lay = state.layout
    theta = corner_angles(state.V, state.F)      # welds keep the faces, their order and their angles
    for _ in range(max_rounds):
        angle_sum = np.bincount(state.F.ravel(), weights=theta.ravel(), minlength=len(state.origin))
        pairs = _crack_welds(state.uv, lay, tol, angle_sum, angle_tol)
        if not pairs:
            break
        state.weld(pairs)     # carries uv over: the next round reads the same flattening
        welded += len(pairs)
        lay = piece_layout(state.F, len(state.origin), state.src)
    return welded


# --------------------------------------------------------------------------- merging


def merge_piece(state: CutState, lay, p) -> bool:
    """Weld piece p to the neighbour it shares most glued edges with such that the union is a disk."""
    e, partner = lay.bedges, lay.partner
    rows = np.arange(lay.offsets[p], lay.offsets[p + 1])
    q_rows = partner[rows]
    ok = q_rows >= 0
    if not ok.any():
        return False
    nb_piece = lay.bpiece[q_rows[ok]]
    cand = [c for c in np.unique(nb_piece) if c != p]
    cand.sort(key=lambda c: -np.sum(nb_piece == c))
    for c in cand:
        sel = rows[ok][nb_piece == c]
        qq = partner[sel]
        pairs = np.concatenate([np.stack([e[sel, 0], e[qq, 1]], 1), np.stack([e[sel, 1], e[qq, 0]], 1)])
        F2, _ = weld_pairs(state.F, len(state.origin), pairs)
        faces = np.flatnonzero((lay.piece == p) | (lay.piece == c))
        if is_disk(F2[faces]):
            state.weld(pairs)
            return True
    return False


def glued_rows_between(lay, p, q) -> np.ndarray:
    """Boundary rows of piece ``p`` (in loop order) glued to a copy on piece ``q``."""
    rows = np.arange(lay.offsets[p], lay.offsets[p + 1])
    prt = lay.partner[rows]
    ok = prt >= 0
    return rows[ok][lay.bpiece[prt[ok]] == q]


def glued_pairs_between(lay, p, q, rows=None) -> np.ndarray:
    """(k, 2) vertex pairs that weld piece ``p`` to piece ``q`` along every glued edge they share
    (``rows``: only along these boundary rows of ``p``): each edge's two copies, the start of one with
    the end of the other — rows ``(p start, q end)`` then ``(p end, q start)``."""
    e, partner = lay.bedges, lay.partner
    sel = glued_rows_between(lay, p, q) if rows is None else np.asarray(rows)
    qq = partner[sel]
    return np.concatenate([np.stack([e[sel, 0], e[qq, 1]], 1), np.stack([e[sel, 1], e[qq, 0]], 1)])


def contiguous_runs(rows, start: int, length: int) -> list:
    """Split boundary rows of one loop (sorted; the loop is ``start .. start + length − 1``, cyclic)
    into runs of consecutive rows, longest first."""
    rows = np.asarray(rows)
    if len(rows) == 0:
        return []
    pos = rows - start
    breaks = np.flatnonzero(np.diff(pos) != 1) + 1
    runs = np.split(rows, breaks)
    if len(runs) > 1 and pos[0] == 0 and pos[-1] == length - 1:      # the run through the loop's start
        runs = [np.concatenate([runs[-1], runs[0]])] + runs[1:-1]
    return sorted(runs, key=len, reverse=True)


def glued_fold_deg(state: CutState, lay, p, q) -> float:
    """Largest angle (degrees) between the normals of the two faces on either side of a glued edge
    shared by pieces ``p`` and ``q`` (the fold the paper makes there once they are joined); 0 when
    they share none."""
    pairs = glued_pairs_between(lay, p, q)
    if len(pairs) == 0:
        return 0.0
    n = len(state.origin)
    F = state.F
    keys = np.concatenate([F[:, 0] * n + F[:, 1], F[:, 1] * n + F[:, 2], F[:, 2] * n + F[:, 0]])
    owner = np.tile(np.arange(len(F)), 3)
    order = np.argsort(keys)
    keys, owner = keys[order], owner[order]
    k = len(pairs) // 2                          # rows of glued_pairs_between: (p start, q end), (p end, q start)
    e_p = np.stack([pairs[:k, 0], pairs[k:, 0]], axis=1)        # p's directed edges (start, end)
    e_q = np.stack([pairs[k:, 1], pairs[:k, 1]], axis=1)        # q's copies, reversed: (start, end)
    fp = owner[np.searchsorted(keys, e_p[:, 0] * n + e_p[:, 1])]
    fq = owner[np.searchsorted(keys, e_q[:, 0] * n + e_q[:, 1])]
    N = face_normals(state.V, F[np.r_[fp, fq]])
    cos = np.clip(np.einsum("ij,ij->i", N[:k], N[k:]), -1.0, 1.0)
    return float(np.degrees(np.arccos(cos)).max())


def weld_between(state: CutState, lay, p, q) -> bool:
    """Weld pieces ``p`` and ``q`` along every glued edge they share when their union is a disk, else
    along the longest contiguous run of them that leaves a disk (two pieces glued along two runs, e.g.
    strips around a cylinder, close into an annulus when welded along both)."""
    rows = glued_rows_between(lay, p, q)
    if len(rows) == 0:
        return False
    faces = (lay.piece == p) | (lay.piece == q)
    runs = contiguous_runs(rows, int(lay.offsets[p]), int(lay.offsets[p + 1] - lay.offsets[p]))
    for sel in [rows] + (runs if len(runs) > 1 else []):
        pairs = glued_pairs_between(lay, p, q, sel)
        F2, _ = weld_pairs(state.F, len(state.origin), pairs)
        if is_disk(F2[faces]):
            state.weld(pairs)
            return True
    return False


def merge_small(state: CutState, lay, min_faces: int) -> int:
    """Weld the smallest piece under min_faces that can be welded to a neighbour (union a disk)."""
    sizes = np.bincount(lay.piece, minlength=lay.n_pieces)
    small = [p for p in np.argsort(sizes, kind="stable") if sizes[p] < min_faces]
    if not small or lay.n_pieces < 2:
        return 0
    for p in small:
        if merge_piece(state, lay, p):
            return 1
    return 0


# --------------------------------------------------------------------------- splitting


def overlap_seeds(V, F, uv, faces, ov) -> tuple[list, object]:
    """Pairs of faces (global ids) to separate: for each multiply covered witness point the two faces
    over it farthest apart on the surface; for a flipped triangle, it and the face farthest from it.
    Also returns the piece's dual graph (None when not built)."""
    seeds, G = [], None
    for w in ov["witness"][:8]:
        hit = faces_containing(uv, F[faces], w)
        if len(hit) == 2:                  # the usual case: no distances needed
            seeds.append((faces[hit[0]], faces[hit[1]]))
        elif len(hit) > 2:
            G = dual_graph(V, F, faces) if G is None else G
            D = csgraph.dijkstra(G, directed=False, indices=hit)
            i, j = np.unravel_index(np.argmax(D[:, hit]), (len(hit), len(hit)))
            seeds.append((faces[hit[i]], faces[hit[j]]))
    if len(ov["flipped"]):
        G = dual_graph(V, F, faces) if G is None else G
        f0 = ov["flipped"][0]
        D = csgraph.dijkstra(G, directed=False, indices=[f0])[0]
        seeds.append((faces[f0], faces[int(np.argmax(np.where(np.isfinite(D), D, -1)))]))
    return seeds, G


def split_by_labels(state: CutState, new_label) -> None:
    """Cut every edge between faces of different labels."""
    E, fe = unique_edges(state.F)
    lab = np.repeat(new_label, 3)
    lo = np.full(len(E), np.iinfo(np.int64).max)
    hi = np.full(len(E), -1)
    np.minimum.at(lo, fe.ravel(), lab)
    np.maximum.at(hi, fe.ravel(), lab)
    state.split(lo != hi, E, fe)


def split_parts(state: CutState, lay, new_label, p, seed_pairs, min_faces, nxt, graph=None,
                rule: SplitRule | None = None) -> int:
    """Split piece p between each seed pair whose faces still share a part (``graph``: the piece's
    dual graph, reused while the part is the whole piece), by ``rule`` (None: the default
    :class:`~pipeline.geometry.parameterization.splitting.SplitRule`), the cut stage's seams welded
    inside the piece costed like creases. Returns the new label count."""
    V, F = state.V, state.F
    faces = np.flatnonzero(lay.piece == p)
    for s0, s1 in seed_pairs:
        if new_label[s0] != new_label[s1]:
            continue
        part = faces[new_label[faces] == new_label[s0]]
        whole = graph if len(part) == len(faces) else None
        side = split_piece(V, F, part, (s0, s1), min_faces=min_faces, graph=whole, rule=rule,
                           seam_edges=state.seam_edge_mask)
        if side is not None:
            new_label[part[side]] = nxt
            nxt += 1
    return nxt


def overlapping_pieces(state: CutState, lay, tol: float) -> list:
    """(piece, overlap result) of the pieces not yet checked that overlap or have flipped triangles;
    the others are marked checked."""
    bad = []
    unchecked = np.zeros(lay.n_pieces, dtype=bool)
    unchecked[lay.piece[~state.checked]] = True
    by_piece = np.argsort(lay.piece, kind="stable")          # each piece's faces in order, found once
    start = np.searchsorted(lay.piece[by_piece], np.arange(lay.n_pieces + 1))
    for p in np.flatnonzero(unchecked).tolist():
        faces = by_piece[start[p]:start[p + 1]]
        ov = piece_overlap(state.uv, state.F[faces], lay.loops[p])
        if ov["overlap_area"] > tol * ov["area"] or len(ov["flipped"]):
            bad.append((p, ov))
        else:
            state.checked[faces] = True
    return bad


def split_overlapping(state: CutState, lay, tol: float, min_faces: int, strict_ok: bool,
                      rule: SplitRule | None = None) -> tuple[int, int]:
    """Split every overlapping piece (more than once when it overlaps in several places; ``rule``: how,
    see :func:`split_parts`). Returns
    (splits made, pieces left overlapping); (−2, ·) when nothing could be split and the stuck pieces
    were marked for stricter boundary angles, (−1, ·) when a small stuck piece was welded to a neighbour
    (a piece whose faces were mostly welded so before is left as it is, so this cannot cycle)."""
    bad = overlapping_pieces(state, lay, tol)
    if not bad:
        return 0, 0
    V, F = state.V, state.F
    new_label = lay.piece.copy()
    nxt = lay.n_pieces
    stuck = []
    for p, ov in bad:
        faces = np.flatnonzero(lay.piece == p)
        before = nxt
        seeds, G = overlap_seeds(V, F, state.uv, faces, ov)
        nxt = split_parts(state, lay, new_label, p, seeds, min_faces, nxt, G, rule)
        if nxt == before:
            stuck.append(p)
    splits = nxt - lay.n_pieces
    if splits:
        split_by_labels(state, new_label)
        return splits, len(stuck)
    if min_faces > 1:
        for p in stuck:   # a piece too small to split: weld it to a neighbour and split the union anew
            sel = lay.piece == p
            if state.welded[sel].mean() > 0.5:      # mostly welded before: no weld-split cycles
                continue
            if merge_piece(state, lay, p):
                state.welded |= sel
                return -1, len(stuck)
    if strict_ok:
        fresh = [p for p in stuck if not state.strict_in[state.origin[lay.bedges[lay.offsets[p], 0]]]]
        if fresh:
            state.mark_strict(np.flatnonzero(np.isin(lay.piece, fresh)))
            return -2, len(stuck)
    return 0, len(stuck)


# --------------------------------------------------------------------------- stretch


def _worst_vertex(state: CutState, F, st, f, bm, K, tried):
    """Interior vertex of the 1-ring of face f whose incident triangles stretch most (ties: larger
    |K|), skipping the cut vertices in tried; None when there is none."""
    ring = np.unique(F[np.isin(F, F[f]).any(axis=1)])
    cand = ring[~bm[ring] & ~np.isin(state.src[ring], list(tried))]
    if len(cand) == 0:
        return None
    vst = np.zeros(len(state.origin))
    np.maximum.at(vst, F, np.repeat(st[:, None], 3, axis=1))
    return int(cand[np.lexsort((K[cand], vst[cand]))[-1]])


def cut_stretch(state: CutState, lay, limit: float, min_faces: int, tried: set, skip,
                rule: SplitRule | None = None) -> tuple | None:
    """One refinement step for the worst piece (largest stretch above ``limit``, pieces with a face in
    the mask ``skip`` left out): cut a shortest path (3-D length, inside the piece, never along its
    boundary) from the worst interior vertex near its worst triangle (:func:`_worst_vertex`) to the
    boundary — the path cut sets u = 0 where the conformal scale factor e^u of an uncut cone peaked;
    when there is no such vertex, split the piece in two between its worst triangle and the face
    farthest from it (both parts disks of at least min_faces; ``rule``: how, see :func:`split_parts`).
    ``tried`` collects the developed-mesh
    vertices cut from. Returns ``(faces of the piece changed (bool mask), "cut" or "split")``, or None
    when nothing was done (then the piece is added to ``skip``)."""
    V, F, n = state.V, state.F, len(state.origin)
    st = state.stretch
    worst = np.full(lay.n_pieces, -1.0)
    np.maximum.at(worst, lay.piece[~skip], st[~skip])
    p = int(np.argmax(worst))
    if worst[p] <= limit:
        return None
    faces = np.flatnonzero(lay.piece == p)
    mask = lay.piece == p
    f = int(faces[np.argmax(st[faces])])
    bm = np.zeros(n, dtype=bool)
    bm[lay.bedges[:, 0]] = True
    K = np.abs(angle_defect(V, F, boundary_mask=bm))
    v = _worst_vertex(state, F, st, f, bm, K, tried)
    if v is not None:
        tried.add(int(state.src[v]))
        cut = paths_to_boundary(V, F, bm, [v], mask)
        if cut:
            split_edges(state, cut)
            return mask, "cut"
    if len(faces) >= 2 * min_faces:
        G = dual_graph(V, F, faces)
        D = csgraph.dijkstra(G, directed=False, indices=[int(np.searchsorted(faces, f))])[0]
        far = int(faces[int(np.argmax(np.where(np.isfinite(D), D, -1)))])
        new_label = lay.piece.copy()
        if split_parts(state, lay, new_label, p, [(f, far)], min_faces, lay.n_pieces, G, rule) > lay.n_pieces:
            split_by_labels(state, new_label)
            return mask, "split"
    skip |= mask
    return None
