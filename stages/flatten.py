"""flatten: lay every disk piece of the cut mesh flat, overlap-free, with glued edges matching.

Method (config ``method``): Boundary First Flattening with zero boundary scale factors
(:func:`pipeline.geometry.bff.bff_flatten`; least area distortion of all conformal maps, exact
boundary, one shared length per glued edge pair solved jointly over all pieces) or LSCM as a baseline.
True lengths: UVs are in the input's units times ``scale``; nothing is area-normalised.

Then, in this order:

0. *Strong cones* (``cut_cones_above``): interior vertices the cut left with a large angle defect are
   joined to the boundary by a shortest extra cut (a conformal map concentrates the whole defect there).
1. *Crack gluing* (``reglue_cracks``): where the two copies of a cut edge meet at a slit tip whose 3-D
   angle sum is within ``crack_angle_tolerance`` (rad) of 2π and their far ends land within
   ``crack_tolerance`` × edge length of each other in the plane, the copies are welded (zipping the
   slit from its tip while that holds) and everything is re-flattened; repeated until no crack
   closes (§7.3.3, Figure 7.16 bottom).
2. *Crossing slit tips* (BFF only): a boundary vertex whose plane angle π − k̃ exceeds 360° by more
   than ``extend_tips_above_deg`` (typically a slit tip at a saddle) is cut through along the fan edge
   that halves its angle; afterwards, target curvatures still below π − ``max_boundary_angle_deg`` are
   raised to it and the difference is taken from loop neighbours (:func:`pipeline.geometry.bff.clamp_turning`).
   Steps 0 and 2 are redone after every later change of the cut.
3. *Small pieces* (``min_piece_faces``): a piece under this size is welded to the neighbour it shares
   the most glued edges with, when the union is still a disk.
4. *Overlaps* (``remove_overlaps``): a piece whose outline covers some area twice (winding numbers of
   the noded outline, shapely) or has flipped triangles is split in two along an extra cut between two
   faces that land on top of each other (level sets of the difference of dual-graph distances from
   them, both parts disks of at least ``min_piece_faces`` faces) and re-flattened. A piece too small to
   split is first re-flattened with the stricter ``stuck_boundary_angle_deg``, then welded to a
   neighbour and split anew. Until every piece is overlap-free or ``max_splits`` changes were made
   (``unresolved_pieces`` counts what is left).

Artifact (the sheets stage consumes it; vertices are the flattened cut mesh's, one per piece corner
fan, faces in the cut mesh's order):

* ``V`` (n,3) 3-D positions, ``F`` (m,3);
* ``vertex_fields``: ``uv`` (n,2) float64 plane positions in model units × ``scale``; each piece is
  rotated to its principal axes and the pieces are laid out side by side in shelves
  (``arrays["piece_offset"]`` the translation applied to each piece after the rotation);
  ``source_vertex`` (n,) int64 developed-mesh vertex; ``cut_vertex`` (n,) int64 vertex of the input cut
  mesh it descends from; ``energy``, ``ruling``, ``seam`` carried over from the cut mesh when present;
* ``face_fields``: ``piece`` (m,) int64 0..P−1, ``component`` (m,) the cut stage's component,
  ``log_area_ratio`` (m,) log(A_uv / (scale² A_3d));
* ``arrays``: ``boundary_edges`` (nb,2) int64 directed vertex pairs, piece after piece, each piece's
  loop in order with the piece on the left (counter-clockwise in the plane); ``loop_offsets`` (P+1,)
  piece ``p`` owns rows ``loop_offsets[p]:loop_offsets[p+1]``; ``boundary_piece`` (nb,);
  ``boundary_partner`` (nb,2) int64 ``(piece, edge index within that piece's loop)`` of the other copy
  of a glued edge, ``(−1, −1)`` for an original boundary edge; ``partner_row`` (nb,) row of the partner
  or −1; ``fold_edges`` (k,2) int64 vertex pairs of interior edges with |dihedral| > ``fold_tolerance_deg``
  and ``fold_angle`` (k,) their signed dihedral angle in radians (mountain > 0; from the 3-D positions,
  i.e. the developed mesh); ``piece_offset`` (P,2).
* ``metrics``: pieces, smallest_piece_faces, flipped_triangles, overlap_area_fraction,
  area_distortion_mean/max (|log area ratio|), stretch_p95/max (max(σ1, 1/σ2)), seam_mismatch_max
  (relative length mismatch over glued pairs), abs_K_p99 (|angle defect| of the developed mesh away from
  seams: cut-boundary vertices, seam vertices and their 1-rings excluded), turning_error_max
  (|Σk̃ − 2π|), splits, cones_cut, cracks_glued, tips_extended, turning_clamped, strict_rounds,
  pieces_merged, unresolved_pieces, faces, vertices. Wall time is in the manifest (the engine adds it).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from pipeline.artifacts import MeshArtifact
from pipeline.config import StageConfig

NAME = "flatten"
DESCRIPTION = "BFF (or LSCM) per disk piece, crack gluing, overlap removal by extra cuts"
INPUTS = ("cut",)


class Config(StageConfig):
    method: Literal["bff", "lscm"] = Field("bff", description="bff: Boundary First Flattening (zero boundary "
                                           "scale factors); lscm: least-squares conformal maps (baseline)")
    scale: float = Field(1.0, gt=0, description="UVs are the input's units times this")
    remove_overlaps: bool = Field(True, description="split overlapping pieces along an extra cut")
    max_splits: int = Field(100, ge=0, description="at most this many extra cuts")
    overlap_tolerance: float = Field(1e-6, ge=0, description="a piece counts as overlapping when the area "
                                     "covered twice exceeds this fraction of its area")
    min_piece_faces: int = Field(20, ge=1, description="no piece smaller than this (merge or re-cut)")
    reglue_cracks: bool = Field(True, description="weld cut-edge copies that land within crack_tolerance")
    crack_tolerance: float = Field(0.03, ge=0, description="gap between the two copies, relative to the edge "
                                   "length, below which a slit is zipped shut")
    cut_cones_above: float | None = Field(0.1, gt=0, description="interior vertices whose |angle defect| "
                                          "(rad) exceeds this are joined to the boundary by a shortest extra "
                                          "cut (conformal maps blow up around strong cones); null: off. Keep it "
                                          "above crack_tolerance, or the slit is zipped shut again")
    max_boundary_angle_deg: float | None = Field(360.0, gt=180, le=360, description="BFF: a boundary vertex "
                                                 "whose angle in the plane would exceed this (its two edges cross, "
                                                 "e.g. a slit tip at a saddle) gets this angle, the difference "
                                                 "taken from its loop neighbours; null: pure BFF")
    extend_tips_above_deg: float = Field(3.0, ge=0, description="before that, boundary vertices whose plane "
                                         "angle exceeds 360° by more than this are cut through: the cut is "
                                         "extended along the edge that halves their angle")
    tip_extensions: int = Field(10, ge=0, description="rounds of such extensions")
    stuck_boundary_angle_deg: float = Field(350.0, gt=180, le=360, description="a piece that still overlaps "
                                            "and is too small to split is re-flattened with this limit on its "
                                            "boundary angles before it is welded to a neighbour")
    crack_angle_tolerance: float = Field(0.05, ge=0, description="a slit is zipped only while the vertex "
                                         "that becomes interior has |angle defect| (rad) at most this (BFF "
                                         "spreads such small cones with little distortion)")
    fold_tolerance_deg: float = Field(0.05, ge=0, description="interior edges bending more than this are folds")
    layout_gap: float = Field(0.05, ge=0, description="gap between laid-out pieces, relative to the largest piece")


# --------------------------------------------------------------------------- topology edits


def _weld(F, n, pairs):
    """Merge vertex pairs (k,2): returns (F_new, kept) where kept[v_new] is an old representative."""
    import scipy.sparse as sp
    import scipy.sparse.csgraph as csgraph

    from pipeline.geometry.bff import compact

    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    G = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, lab = csgraph.connected_components(G, directed=False)
    rep = np.full(lab.max() + 1, n, dtype=np.int64)
    np.minimum.at(rep, lab, np.arange(n))
    F2 = rep[lab][F]
    return compact(F2, n)


def _is_disk_piece(F_piece) -> bool:
    from pipeline.geometry.bff import _is_disk

    return _is_disk(F_piece)


class _State:
    """The evolving cut mesh: faces over vertices that each descend from one input cut vertex."""

    def __init__(self, V3, F, src, seam=None):
        self.V3_in, self.src_in = V3, src
        self.F = np.asarray(F, dtype=np.int64)
        self.origin = np.arange(len(V3), dtype=np.int64)
        self.strict = np.zeros(len(V3), dtype=bool)   # per input vertex: stricter boundary angle limit
        self.seam = np.zeros(len(V3), dtype=bool) if seam is None else np.asarray(seam).astype(bool)

    @property
    def V(self):
        return self.V3_in[self.origin]

    @property
    def src(self):
        return self.src_in[self.origin]

    def weld(self, pairs):
        self.F, kept = _weld(self.F, len(self.origin), pairs)
        self.origin = self.origin[kept]

    def split(self, edge_mask, E, fe):
        from pipeline.geometry.bff import split_vertices

        self.F, parent = split_vertices(self.F, edge_mask, E, fe)
        self.origin = self.origin[parent]


def _flatten(state: _State, cfg, clamp: bool = True):
    from pipeline.geometry.bff import bff_flatten, lscm_flatten

    if cfg.method == "lscm":
        return lscm_flatten(state.V, state.F, state.src)
    lo = None
    if cfg.max_boundary_angle_deg is not None and clamp:
        lo = np.full(len(state.origin), np.pi - np.deg2rad(cfg.max_boundary_angle_deg))
        lo[state.strict[state.origin]] = np.pi - np.deg2rad(cfg.stuck_boundary_angle_deg)
    return bff_flatten(state.V, state.F, state.src, min_turning=lo)


def _extend_tips(state: _State, info, lo: float, min_faces: int) -> int:
    """Cut through every boundary vertex whose target turning k̃ is below ``lo`` (plane angle above
    π − lo): extend the cut along the interior edge of its fan closest to halving its angle."""
    from pipeline.geometry.quantities import corner_angles

    lay = info["layout"]
    kt = info.get("k_target_raw", info["k_target"])
    a, b = lay.bedges[:, 0], lay.bedges[:, 1]
    bad = np.flatnonzero(kt[a] < lo - 1e-12)
    if len(bad) == 0:
        return 0
    V, F = state.V, state.F
    n = len(V)
    theta = corner_angles(V, F)
    bm = np.zeros(n, dtype=bool)
    bm[a] = True
    he = {}
    for f, (i, j, k) in enumerate(F.tolist()):
        he[(i, j)] = (f, 0)
        he[(j, k)] = (f, 1)
        he[(k, i)] = (f, 2)
    prev_of = dict(zip(b.tolist(), a.tolist()))
    cut, used = set(), set()
    for r in bad.tolist():
        v, nxt = int(a[r]), int(b[r])
        prv = prev_of[v]
        fans, cum, total = [], 0.0, 0.0
        cur = nxt
        for _ in range(64):
            f, c = he[(v, cur)]            # face with edge v -> cur; c = slot of v in it
            x = int(F[f, (c + 2) % 3])
            total += theta[f, c]
            if x == prv:
                break
            fans.append((x, total))
            cur = x
        else:
            continue
        if not fans:
            continue
        inner = [(abs(t - total / 2), x) for x, t in fans if not bm[x] and x not in used]
        if not inner:
            continue
        x = min(inner)[1]
        used.add(x)   # two extensions meeting at x would cut the piece in two
        cut.add((min(v, x), max(v, x)))
    if not cut:
        return 0
    from pipeline.geometry.mesh import unique_edges

    E, fe = unique_edges(F)
    keys = E[:, 0] * n + E[:, 1]
    mask = np.isin(keys, np.array([p * n + q for p, q in cut], dtype=np.int64))
    state.split(mask, E, fe)
    return len(cut)


def _cut_cones(state: _State, tol: float) -> int:
    """Join every interior vertex with |K| > tol to its nearest boundary vertex by an edge path and cut
    along it (the paths form a forest rooted on the boundary, so every piece stays a disk)."""
    import scipy.sparse as sp
    import scipy.sparse.csgraph as csgraph

    from pipeline.geometry.mesh import boundary_vertex_mask, unique_edges
    from pipeline.geometry.quantities import angle_defect

    V, F = state.V, state.F
    n = len(V)
    bm = boundary_vertex_mask(F, n)
    K = angle_defect(V, F, boundary_mask=bm)
    cones = np.flatnonzero(~bm & (np.abs(K) > tol))
    if len(cones) == 0:
        return 0
    E, fe = unique_edges(F)
    w = np.linalg.norm(V[E[:, 1]] - V[E[:, 0]], axis=1)
    G = sp.coo_matrix((np.r_[w, w], (np.r_[E[:, 0], E[:, 1]], np.r_[E[:, 1], E[:, 0]])), shape=(n, n)).tocsr()
    # paths may not run along the boundary
    inner_only = ~(bm[E[:, 0]] & bm[E[:, 1]])
    G = sp.coo_matrix((np.r_[w, w][np.r_[inner_only, inner_only]],
                       (np.r_[E[:, 0], E[:, 1]][np.r_[inner_only, inner_only]],
                        np.r_[E[:, 1], E[:, 0]][np.r_[inner_only, inner_only]])), shape=(n, n)).tocsr()
    _, pred, _ = csgraph.dijkstra(G, directed=False, indices=np.flatnonzero(bm), min_only=True,
                                  return_predecessors=True)
    cut = set()
    for v in cones.tolist():
        while not bm[v] and pred[v] >= 0:
            u = int(pred[v])
            cut.add((min(u, v), max(u, v)))
            v = u
    if not cut:
        return 0
    keys = E[:, 0] * n + E[:, 1]
    mask = np.isin(keys, np.array([a * n + b for a, b in cut], dtype=np.int64))
    state.split(mask, E, fe)
    return len(cones)


def _crack_welds(uv, lay, tol: float, angle_sum, seam, angle_tol: float):
    """Vertex pairs to weld, zipping each slit from its tip: the tip's two edges are the copies of one
    cut edge, their far ends land within tol × edge length in the plane and the vertex that the weld
    makes interior has a 3-D angle sum within tol (rad) of 2π; the zip walks on while that holds."""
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


def _zip_cracks(state: _State, uv, tol: float, angle_tol: float, max_rounds: int = 10000) -> int:
    """Zip slits shut from their tips while the two sides land within tol (uv of one flattening)."""
    from pipeline.geometry.bff import piece_layout
    from pipeline.geometry.quantities import corner_angles

    welded = 0
    uv = uv.copy()
    for _ in range(max_rounds):
        lay = piece_layout(state.F, len(state.origin), state.src)
        theta = corner_angles(state.V, state.F)
        angle_sum = np.bincount(state.F.ravel(), weights=theta.ravel(), minlength=len(state.origin))
        pairs = _crack_welds(uv, lay, tol, angle_sum, state.seam[state.origin], angle_tol)
        if not pairs:
            break
        n_before = len(state.origin)
        keep_uv = uv
        state.F, kept = _weld(state.F, n_before, pairs)
        state.origin = state.origin[kept]
        uv = keep_uv[kept]
        welded += len(pairs)
    return welded


def _merge_small(state: _State, lay, min_faces: int) -> int:
    """Weld each piece smaller than min_faces to the neighbour it shares most glued edges with, when the
    union stays a disk. Returns the number of merges."""
    sizes = np.bincount(lay.piece, minlength=lay.n_pieces)
    small = [p for p in np.argsort(sizes, kind="stable") if sizes[p] < min_faces]
    if not small or lay.n_pieces < 2:
        return 0
    for p in small:
        if _merge_piece(state, lay, p):
            return 1
    return 0


def _merge_piece(state: _State, lay, p) -> bool:
    """Weld piece p to the neighbour it shares most glued edges with such that the union is a disk."""
    e, partner = lay.bedges, lay.partner
    if True:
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
            F2, kept = _weld(state.F, len(state.origin), pairs)
            faces = np.flatnonzero((lay.piece == p) | (lay.piece == c))
            if _is_disk_piece(F2[faces]):
                state.F, state.origin = F2, state.origin[kept]
                return True
    return False


def _split_overlapping(state: _State, uv, lay, cfg: Config) -> tuple[int, int]:
    """Split every overlapping piece (more than once when it overlaps in several places). Returns (splits made, pieces left overlapping); (−1, ·) when
    nothing could be split and a small overlapping piece was welded to a neighbour instead."""
    from pipeline.geometry.bff import _dual_graph, faces_containing, piece_overlap, split_piece
    from pipeline.geometry.mesh import unique_edges
    import scipy.sparse.csgraph as csgraph

    V, F = state.V, state.F
    new_label = lay.piece.copy()
    nxt = lay.n_pieces
    splits, stuck = 0, 0
    stuck_pieces = []
    for p in range(lay.n_pieces):
        faces = np.flatnonzero(lay.piece == p)
        ov = piece_overlap(uv, F[faces], lay.loops[p])
        bad = ov["overlap_area"] > cfg.overlap_tolerance * ov["area"]
        if not bad and len(ov["flipped"]) == 0:
            continue
        seed_pairs = []
        G = None
        for w in ov["witness"][:8]:
            hit = faces_containing(uv, F[faces], w)
            if len(hit) >= 2:
                if G is None:
                    G = _dual_graph(V, F, faces)
                D = csgraph.dijkstra(G, directed=False, indices=hit)
                i, j = np.unravel_index(np.argmax(D[:, hit]), (len(hit), len(hit)))
                seed_pairs.append((faces[hit[i]], faces[hit[j]]))
        if len(ov["flipped"]):
            if G is None:
                G = _dual_graph(V, F, faces)
            f0 = ov["flipped"][0]
            D = csgraph.dijkstra(G, directed=False, indices=[f0])[0]
            seed_pairs.append((faces[f0], faces[int(np.argmax(np.where(np.isfinite(D), D, -1)))]))
        done = False
        for s0, s1 in seed_pairs:
            # several witnesses of one piece: split again whenever both faces still share a part
            if new_label[s0] != new_label[s1]:
                continue
            part = faces[new_label[faces] == new_label[s0]]
            side = split_piece(V, F, part, (s0, s1), min_faces=cfg.min_piece_faces)
            if side is not None:
                new_label[part[side]] = nxt
                nxt += 1
                splits += 1
                done = True
        if not done:
            stuck += 1
            stuck_pieces.append(p)
    if not splits and stuck_pieces and cfg.method == "bff" and cfg.max_boundary_angle_deg is not None:
        fresh = [p for p in stuck_pieces if not state.strict[state.origin[lay.bedges[lay.offsets[p], 0]]]]
        if fresh:
            for p in fresh:
                state.strict[state.origin[np.unique(F[lay.piece == p])]] = True
            return -2, stuck
    if not splits and stuck_pieces and cfg.min_piece_faces > 1:
        # a piece too small to split: weld it to a neighbour (still a disk) and split the union anew
        for p in stuck_pieces:
            if _merge_piece(state, lay, p):
                return -1, stuck
    if splits:
        E, fe = unique_edges(F)
        flat = fe.ravel()
        lab = np.repeat(new_label, 3)
        lo = np.full(len(E), np.iinfo(np.int64).max)
        hi = np.full(len(E), -1)
        np.minimum.at(lo, flat, lab)
        np.maximum.at(hi, flat, lab)
        state.split(lo != hi, E, fe)
    return splits, stuck


def _layout(uv, F, piece, P, gap_rel):
    """Rotate each piece so its principal axis is horizontal, then place the pieces in shelves (rows)
    side by side. Returns (uv, offsets (P,2)) — the offset is applied after the rotation."""
    n = len(uv)
    vpiece = np.full(n, -1, dtype=np.int64)
    vpiece[F.ravel()] = np.repeat(piece, 3)
    uv = uv.copy()
    for p in range(P):
        sel = vpiece == p
        X = uv[sel] - uv[sel].mean(axis=0)
        w, U = np.linalg.eigh(X.T @ X)
        R = U[:, ::-1]
        if np.linalg.det(R) < 0:
            R[:, 1] *= -1
        uv[sel] = X @ R
    lo = np.full((P, 2), np.inf)
    hi = np.full((P, 2), -np.inf)
    np.minimum.at(lo, vpiece, uv)
    np.maximum.at(hi, vpiece, uv)
    size = hi - lo
    gap = gap_rel * float(size.max()) if P else 0.0
    width = max(float(np.sqrt((size[:, 0] + gap) @ (size[:, 1] + gap)) * 1.3), float(size[:, 0].max()))
    off = np.zeros((P, 2))
    x = y = row_h = 0.0
    for p in range(P):
        if x > 0 and x + size[p, 0] > width:
            x, y, row_h = 0.0, y + row_h + gap, 0.0
        off[p] = (x - lo[p, 0], y - lo[p, 1])
        x += size[p, 0] + gap
        row_h = max(row_h, size[p, 1])
    return uv + off[vpiece], off


# --------------------------------------------------------------------------- the stage


def run(inputs: dict, config: Config, context) -> MeshArtifact:
    """Flatten ``inputs['cut']`` (a cut mesh of disk pieces, see the cut stage) into overlap-free pieces."""
    from pipeline.geometry.bff import (glue_mismatch, piece_layout, piece_overlap, signed_uv_areas,
                                       triangle_stretch)
    from pipeline.geometry.mesh import unique_edges
    from pipeline.geometry.quantities import angle_defect, dihedral_angles, face_areas

    cut = inputs["cut"]
    V_in, F_in = np.asarray(cut.V), np.asarray(cut.F)
    src_in = np.asarray(cut.vertex_fields.get("source_vertex", np.arange(len(V_in))), dtype=np.int64)
    state = _State(V_in, F_in, src_in, cut.vertex_fields.get("seam"))
    try:
        piece_layout(F_in, len(V_in), src_in)
    except ValueError as exc:
        raise ValueError(f"flatten: the cut mesh is not a set of topological disks ({exc}); "
                         "run the cut stage first") from None
    counts = {"splits": 0, "cracks": 0, "merged": 0, "cones": 0, "tips": 0, "strict": 0}
    stuck = 0

    def settle():
        """After a change of the cut: cut strong cones, cut through crossing slit tips, flatten."""
        if config.cut_cones_above is not None:
            counts["cones"] += _cut_cones(state, config.cut_cones_above)
        uv, info = _flatten(state, config)
        if config.method == "bff" and config.max_boundary_angle_deg is not None:
            lo = -np.pi - np.deg2rad(config.extend_tips_above_deg)
            for _ in range(config.tip_extensions):
                k = _extend_tips(state, info, lo, config.min_piece_faces)
                if not k:
                    break
                counts["tips"] += k
                uv, info = _flatten(state, config)
        return uv, info

    with context.progress(total=None, desc="flatten", unit="pass") as bar:
        if config.cut_cones_above is not None:
            counts["cones"] += _cut_cones(state, config.cut_cones_above)
        uv, info = _flatten(state, config, clamp=False)
        bar.update()
        if config.reglue_cracks and config.crack_tolerance > 0:
            for _ in range(5):
                k = _zip_cracks(state, uv, config.crack_tolerance, config.crack_angle_tolerance)
                if not k:
                    break
                counts["cracks"] += k
                uv, info = _flatten(state, config, clamp=False)
                bar.update()
        uv, info = settle()
        for _ in range(100):
            k = _merge_small(state, info["layout"], config.min_piece_faces)
            if not k:
                break
            counts["merged"] += k
            uv, info = settle()
            bar.update()
        if config.remove_overlaps:
            while counts["splits"] + counts["merged"] + counts["strict"] < config.max_splits:
                k, stuck = _split_overlapping(state, uv, info["layout"], config)
                if not k:
                    break
                if k == -2:   # no split possible: stricter boundary angles for the stuck pieces
                    counts["strict"] += 1
                elif k < 0:   # no split possible: a small piece was welded to a neighbour instead
                    counts["merged"] += 1
                else:
                    counts["splits"] += k
                uv, info = settle()
                bar.set_description(f"flatten: {info['layout'].n_pieces} pieces")
                bar.update()
    splits, cracks, merged, cones, tips = (counts[k] for k in ("splits", "cracks", "merged", "cones", "tips"))
    lay = info["layout"]
    V, F = state.V, state.F
    P = lay.n_pieces
    uv = uv * config.scale

    # ---- metrics
    A3 = face_areas(V, F) * config.scale ** 2
    Auv = signed_uv_areas(uv, F)
    flipped = int((Auv <= 0).sum())
    logr = np.log(np.maximum(np.abs(Auv), 1e-300) / A3)
    s1, s2 = triangle_stretch(V * config.scale, F, uv)
    stretch = np.maximum(s1, 1.0 / np.maximum(s2, 1e-300))
    overlap = 0.0
    stuck = 0
    for p in range(P):
        faces = lay.piece == p
        ov = piece_overlap(uv, F[faces], lay.loops[p])
        overlap += ov["overlap_area"]
        stuck += (ov["overlap_area"] > config.overlap_tolerance * ov["area"]) or len(ov["flipped"]) > 0
    mism = glue_mismatch(uv, lay)
    n = len(V)
    bmask = np.zeros(n, dtype=bool)
    bmask[lay.bedges[:, 0]] = True
    K = angle_defect(V, F, boundary_mask=bmask)
    E, fe = unique_edges(F)
    seam = np.asarray(cut.vertex_fields["seam"])[state.origin].astype(bool) if "seam" in cut.vertex_fields \
        else np.zeros(n, dtype=bool)
    near = seam.copy()
    near[E[seam[E[:, 0]], 1]] = True
    near[E[seam[E[:, 1]], 0]] = True
    away = ~bmask & ~near
    sizes = np.bincount(lay.piece, minlength=P)
    turning = info.get("turning")
    metrics = {
        "pieces": P, "smallest_piece_faces": int(sizes.min()) if P else 0, "flipped_triangles": flipped,
        "overlap_area_fraction": overlap / max(float(A3.sum()), 1e-300),
        "area_distortion_mean": float(np.abs(logr).mean()), "area_distortion_max": float(np.abs(logr).max()),
        "stretch_p95": float(np.percentile(stretch, 95)), "stretch_max": float(stretch.max()),
        "seam_mismatch_max": float(mism.max()) if len(mism) else 0.0,
        "abs_K_p99": float(np.percentile(np.abs(K[away]), 99)) if away.any() else 0.0,
        "turning_error_max": float(np.abs(turning - 2 * np.pi).max()) if turning is not None and P else 0.0,
        "splits": splits, "cones_cut": cones, "tips_extended": tips, "strict_rounds": counts["strict"], "turning_clamped": info.get("clamped", 0), "cracks_glued": cracks, "pieces_merged": merged, "unresolved_pieces": int(stuck),
        "faces": len(F), "vertices": n,
    }

    # ---- artifact
    uv_laid, offset = _layout(uv, F, lay.piece, P, config.layout_gap)
    rows = lay.partner
    local = np.arange(len(rows)) - lay.offsets[lay.bpiece]
    partner = np.full((len(rows), 2), -1, dtype=np.int64)
    g = rows >= 0
    partner[g, 0] = lay.bpiece[rows[g]]
    partner[g, 1] = local[rows[g]]
    theta = dihedral_angles(V, F, (E, fe))
    cnt = np.bincount(fe.ravel(), minlength=len(E))
    fold = (cnt == 2) & (np.abs(theta) > np.deg2rad(config.fold_tolerance_deg))
    vfields = {"uv": uv_laid, "source_vertex": state.src, "cut_vertex": state.origin}
    for name in ("energy", "ruling", "seam"):
        if name in cut.vertex_fields:
            vfields[name] = np.asarray(cut.vertex_fields[name])[state.origin]
    ffields = {"piece": lay.piece.astype(np.int64), "log_area_ratio": logr}
    if "component" in cut.face_fields:
        ffields["component"] = np.asarray(cut.face_fields["component"], dtype=np.int64)
    arrays = {"boundary_edges": lay.bedges, "loop_offsets": lay.offsets.astype(np.int64),
              "boundary_piece": lay.bpiece.astype(np.int64), "boundary_partner": partner,
              "partner_row": rows.astype(np.int64), "fold_edges": E[fold], "fold_angle": theta[fold],
              "piece_offset": offset}
    info_json = {"method": config.method, "scale": config.scale, "units": "input units x scale"}
    return MeshArtifact(V=V, F=F, vertex_fields=vfields, face_fields=ffields, arrays=arrays,
                        metrics=metrics, info=info_json)


def preview(artifact: MeshArtifact, path: Path) -> None:
    """The pieces laid out in the plane, coloured by log area distortion, outlines in black."""
    from matplotlib.collections import LineCollection, PolyCollection

    from pipeline.report import _figure, save_png

    uv, F = artifact.vertex_fields["uv"], artifact.F
    val = artifact.face_fields["log_area_ratio"]
    lim = max(float(np.abs(val).max()), 1e-6)
    plt, fig = _figure((7.0, 5.0))
    ax = fig.add_subplot(111)
    coll = PolyCollection(uv[F], array=val, cmap="coolwarm", edgecolors="none")
    coll.set_clim(-lim, lim)
    ax.add_collection(coll)
    be = artifact.arrays["boundary_edges"]
    ax.add_collection(LineCollection(uv[be], colors="k", linewidths=0.6))
    fe = artifact.arrays["fold_edges"]
    if len(fe):
        ax.add_collection(LineCollection(uv[fe], colors=(0, 0, 0, 0.25), linewidths=0.3))
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_axis_off()
    fig.colorbar(coll, ax=ax, shrink=0.7, label="log(A_uv / A_3d)")
    m = artifact.metrics
    ax.set_title(f"flatten: {int(m['pieces'])} pieces, stretch p95 {m['stretch_p95']:.4f} max "
                 f"{m['stretch_max']:.4f}, overlap {100 * m['overlap_area_fraction']:.2f} %", fontsize=9)
    fig.tight_layout()
    save_png(fig, path)
