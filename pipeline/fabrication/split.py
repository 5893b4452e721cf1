"""Split a flattened piece that is too large for a sheet into parts glued along a new seam.

A flattened piece is already isometric to its 3-D surface, so a part needs no new flattening: the
faces of the piece are divided between two sides of a straight line across the piece's long axis,
the vertices on the dividing edge path are duplicated, and the two copies of every dividing edge
become a new glued pair (equal lengths by construction: they are the same uv segment). Among the
candidate lines (positions along the long axis) the one whose dividing path runs most along fold
edges (score lines) and is shortest is chosen, so the new seam follows a crease when there is one.

``split_piece(arrays, p, fold_tol)`` works on the flatten artifact's arrays (module docstring of
``stages/flatten.py``) and returns new arrays with piece ``p`` replaced by its first part and the
other parts appended as new pieces, or ``None`` when no candidate gives parts that are each a
topological disk with one boundary loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.geometry.core.topology import (boundary_edges, boundary_loops, face_adjacency, face_components,
                                             unique_edges)


@dataclass(frozen=True)
class FlatPieces:
    """The parts of a flatten artifact that describe pieces (all that a split changes)."""

    V: np.ndarray                 # (n,3) 3-D positions
    F: np.ndarray                 # (m,3)
    uv: np.ndarray                # (n,2)
    vertex_rows: np.ndarray       # (n,) the artifact vertex each vertex copies (for other vertex fields)
    piece: np.ndarray             # (m,)
    boundary_edges: np.ndarray    # (nb,2) directed, piece on the left, piece after piece
    loop_offsets: np.ndarray      # (P+1,)
    partner_row: np.ndarray       # (nb,) or -1
    fold_edges: np.ndarray        # (k,2)
    fold_angle: np.ndarray        # (k,)

    @classmethod
    def from_artifact(cls, art) -> "FlatPieces":
        a = art.arrays
        return cls(V=np.asarray(art.V, float), F=np.asarray(art.F, np.int64),
                   uv=np.asarray(art.vertex_fields["uv"], float), vertex_rows=np.arange(len(art.V)),
                   piece=np.asarray(art.face_fields["piece"], np.int64),
                   boundary_edges=np.asarray(a["boundary_edges"], np.int64),
                   loop_offsets=np.asarray(a["loop_offsets"], np.int64),
                   partner_row=np.asarray(a["partner_row"], np.int64),
                   fold_edges=np.asarray(a["fold_edges"], np.int64).reshape(-1, 2),
                   fold_angle=np.asarray(a["fold_angle"], float).reshape(-1))

    @property
    def pieces(self) -> int:
        return len(self.loop_offsets) - 1


def boundary_loop(F: np.ndarray) -> np.ndarray | None:
    """The one boundary loop of a disk-like face set, as directed edges (k,2) with the faces on the
    left, in order, starting with the first boundary half-edge of ``F`` in the order edges 0→1, then
    1→2, then 2→0 of every face; None when the boundary is not a single closed loop through distinct
    vertices (:func:`~pipeline.geometry.core.topology.boundary_loops`, rotated to that start)."""
    B = boundary_edges(F)
    if len(B) < 3 or len(np.unique(B[:, 0])) != len(B) or len(np.unique(B[:, 1])) != len(B) \
            or not np.array_equal(np.unique(B[:, 0]), np.unique(B[:, 1])):
        return None   # empty, a vertex where the boundary touches itself, or an open chain
    loops = boundary_loops(F)
    if len(loops) != 1:
        return None
    E, fe = unique_edges(F)
    on_boundary = np.bincount(fe.ravel(), minlength=len(E))[fe] == 1     # per corner: its opposite edge
    # half-edge slot j of face f runs F[f, j] -> F[f, (j+1) % 3]: the edge opposite corner (j+2) % 3
    slot, face = divmod(int(np.flatnonzero(on_boundary[:, [2, 0, 1]].T.ravel())[0]), len(F))
    loop = np.roll(loops[0], -int(np.flatnonzero(loops[0] == F[face, slot])[0]))
    return np.stack([loop, np.roll(loop, -1)], axis=1)


def _edge_key(E: np.ndarray, n: int) -> np.ndarray:
    """Undirected edge key min·n + max (int64)."""
    E = np.sort(np.asarray(E, np.int64), axis=1)
    return E[:, 0] * n + E[:, 1]


def _candidate_sides(uv: np.ndarray, F: np.ndarray, parts: int = 9) -> list[np.ndarray]:
    """Face side labels (bool) for lines across the piece's long axis at several positions."""
    c = uv[F].mean(axis=1)
    d = c - c.mean(axis=0)
    _, _, vt = np.linalg.svd(d, full_matrices=False)
    s = d @ vt[0]
    qs = np.quantile(s, np.linspace(0.3, 0.7, parts))
    return [s > q for q in qs]


def split_piece(fp: FlatPieces, p: int, fold_tol: float) -> FlatPieces | None:
    """``fp`` with piece ``p`` divided in two along the best candidate line (module docstring)."""
    fids = np.flatnonzero(fp.piece == p)
    Fp = fp.F[fids]
    n = len(fp.V)
    fold_keys = _edge_key(fp.fold_edges[np.abs(fp.fold_angle) > fold_tol], n)
    scored = []
    for side in _candidate_sides(fp.uv, Fp):
        if side.all() or not side.any():
            continue
        A, B = Fp[side], Fp[~side]
        he = np.concatenate([A[:, [0, 1]], A[:, [1, 2]], A[:, [2, 0]]])
        opp = np.concatenate([B[:, [1, 0]], B[:, [2, 1]], B[:, [0, 2]]])
        cut = he[np.isin(he[:, 0] * n + he[:, 1], opp[:, 0] * n + opp[:, 1])]
        if not len(cut):
            continue
        length = np.linalg.norm(fp.uv[cut[:, 0]] - fp.uv[cut[:, 1]], axis=1)
        on_fold = np.isin(_edge_key(cut, n), fold_keys)
        scored.append((float(length[~on_fold].sum() + 0.25 * length[on_fold].sum()), len(scored), side))
    for _, _, side in sorted(scored, key=lambda t: t[:2]):   # best first; the first clean division wins
        shared = np.intersect1d(Fp[side].ravel(), Fp[~side].ravel())
        trial = _apply_split(fp, p, fids, side, shared)
        if trial is not None:
            return trial
    return None


def _apply_split(fp: FlatPieces, p: int, fids: np.ndarray, side: np.ndarray, shared: np.ndarray):
    """Duplicate the shared vertices for the ``~side`` faces, rebuild loops and glue; None if a part
    is not a disk with one loop."""
    n = len(fp.V)
    dup = np.full(n, -1, np.int64)
    dup[shared] = n + np.arange(len(shared))
    F = fp.F.copy()
    b_faces = fids[~side]
    Fb = F[b_faces]
    F[b_faces] = np.where(dup[Fb] >= 0, dup[Fb], Fb)
    orig = np.concatenate([np.arange(n), shared])          # new vertex -> the vertex it copies
    piece = fp.piece.copy()
    parts = []
    for label_side in (side, ~side):
        sub = fids[label_side]
        _, comp = face_components(face_adjacency(F[sub]))
        parts.extend(sub[comp == c] for c in range(comp.max() + 1))
    new_ids = [p] + [fp.pieces + i for i in range(len(parts) - 1)]
    loops = {}
    for pid, faces in zip(new_ids, parts):
        loop = boundary_loop(F[faces])
        if loop is None:
            return None
        piece[faces] = pid
        loops[pid] = loop
    # loops of all pieces, piece after piece; rows of untouched pieces are copied
    P = fp.pieces + len(parts) - 1
    old_off = fp.loop_offsets
    rows_be, offsets, src_row = [], [0], []
    for q in range(P):
        if q in loops:
            rows_be.append(loops[q])
            src_row.append(np.full(len(loops[q]), -1, np.int64))
        else:
            rows_be.append(fp.boundary_edges[old_off[q]:old_off[q + 1]])
            src_row.append(np.arange(old_off[q], old_off[q + 1]))
        offsets.append(offsets[-1] + len(rows_be[-1]))
    be = np.concatenate(rows_be)
    src = np.concatenate(src_row)
    # rows of the split piece's parts: an edge that was on the old loop keeps its old partner; the
    # others are the new seam, glued to the reversed edge in another part
    m = len(orig)
    old_code = {int(a) * n + int(b): r for r, (a, b) in
                enumerate(fp.boundary_edges[old_off[p]:old_off[p + 1]].tolist(), start=int(old_off[p]))}
    oa, ob = orig[be[:, 0]], orig[be[:, 1]]
    new = src < 0
    src[new] = [old_code.get(int(a) * n + int(b), -1) for a, b in zip(oa[new], ob[new])]  # loop rows only
    row_of_old = np.full(len(fp.boundary_edges), -1, np.int64)
    row_of_old[src[src >= 0]] = np.flatnonzero(src >= 0)
    partner = np.full(len(be), -1, np.int64)
    has = src >= 0
    old_partner = fp.partner_row[src[has]]
    partner[has] = np.where(old_partner >= 0, row_of_old[np.maximum(old_partner, 0)], -1)
    seam = np.flatnonzero(~has)
    code = {int(a) * m + int(b): r for r, a, b in zip(seam.tolist(), oa[seam].tolist(), ob[seam].tolist())}
    for r, a, b in zip(seam.tolist(), oa[seam].tolist(), ob[seam].tolist()):
        q = code.get(int(b) * m + int(a), -1)
        if q < 0:
            return None   # a new boundary edge without its other copy: not a clean division
        partner[r] = q
    # fold edges: the split piece's folds follow their faces' part; folds on the new seam disappear
    fold = fp.fold_edges
    he = np.concatenate([fp.F[fids][:, [0, 1]], fp.F[fids][:, [1, 2]], fp.F[fids][:, [2, 0]]])
    hk = _edge_key(he, n)
    order = np.argsort(hk, kind="stable")
    in_b = np.isin(np.tile(fids, 3), b_faces)[order]
    fk = _edge_key(fold, n)
    lo = np.searchsorted(hk[order], fk, "left")
    hi = np.searchsorted(hk[order], fk, "right")
    cs = np.concatenate([[0], np.cumsum(in_b)])
    n_b, total = cs[hi] - cs[lo], hi - lo
    keep = ~((total > 0) & (n_b > 0) & (n_b < total))
    to_b = (total > 0) & (n_b == total)
    fold = fold.copy()
    fold[to_b] = np.where(dup[fold[to_b]] >= 0, dup[fold[to_b]], fold[to_b])
    folds, angles = fold[keep], fp.fold_angle[keep]
    return FlatPieces(V=fp.V[orig], F=F, uv=fp.uv[orig], vertex_rows=fp.vertex_rows[orig], piece=piece,
                      boundary_edges=be, loop_offsets=np.asarray(offsets, np.int64), partner_row=partner,
                      fold_edges=np.asarray(folds, np.int64).reshape(-1, 2), fold_angle=np.asarray(angles, float))


def to_artifact(fp: FlatPieces, art):
    """A flatten-like artifact carrying ``fp`` (other vertex and face fields copied along)."""
    from pipeline.artifacts import MeshArtifact

    P = fp.pieces
    bpiece = np.repeat(np.arange(P), np.diff(fp.loop_offsets))
    loop_index = np.arange(len(fp.boundary_edges)) - fp.loop_offsets[bpiece]
    bpartner = np.where(fp.partner_row[:, None] >= 0,
                        np.stack([bpiece[np.maximum(fp.partner_row, 0)], loop_index[np.maximum(fp.partner_row, 0)]], 1),
                        -1)
    vfields = {k: np.asarray(v)[fp.vertex_rows] for k, v in art.vertex_fields.items() if k != "uv"}
    vfields["uv"] = fp.uv
    ffields = {k: np.asarray(v) for k, v in art.face_fields.items()}
    ffields["piece"] = fp.piece
    arrays = dict(art.arrays)
    offset = np.asarray(arrays.get("piece_offset", np.zeros((0, 2))), float).reshape(-1, 2)
    arrays.update(boundary_edges=fp.boundary_edges, loop_offsets=fp.loop_offsets, boundary_piece=bpiece,
                  boundary_partner=bpartner, partner_row=fp.partner_row, fold_edges=fp.fold_edges,
                  fold_angle=fp.fold_angle,
                  piece_offset=np.vstack([offset, np.zeros((P - len(offset), 2))]) if len(offset) < P else offset)
    return MeshArtifact(V=fp.V, F=fp.F, vertex_fields=vfields, face_fields=ffields, arrays=arrays,
                        metrics=dict(art.metrics), info=dict(art.info or {}))


def split_oversize(art, k: float, usable: tuple[float, float], room: float, fold_tol: float, rotation: bool,
                   rotations: int, rounds: int = 64):
    """``(artifact, number of splits)``: the flatten artifact ``art`` with every piece that is too large
    for the usable sheet area at ``k`` mm per uv unit split (:func:`split_piece`) until it fits or no
    clean split is left (at most ``rounds`` passes).  A piece is too large when the convex hull of its
    outline grown by ``room`` (mm: space for tabs and gaps) has a
    :func:`~pipeline.fabrication.nesting.fit_ratio` below 1.  ``art`` itself when nothing was split."""
    from shapely.geometry import MultiPoint

    from pipeline.fabrication.nesting import fit_ratio

    fp = FlatPieces.from_artifact(art)

    def too_big(p: int) -> bool:
        rows = fp.boundary_edges[fp.loop_offsets[p]:fp.loop_offsets[p + 1], 0]
        hull = MultiPoint(fp.uv[rows] * k).convex_hull.buffer(room)   # the bounds are those of the points
        return fit_ratio(hull, usable, rotation, rotations) < 1.0

    splits, stuck = 0, set()
    for _ in range(rounds):
        big = [p for p in range(fp.pieces) if p not in stuck and too_big(p)]
        if not big:
            break
        for p in big:
            parts = split_piece(fp, p, fold_tol)
            if parts is None:
                stuck.add(p)
            else:
                fp, splits = parts, splits + 1
    return (to_artifact(fp, art) if splits else art), splits
