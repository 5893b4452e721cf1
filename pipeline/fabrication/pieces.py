"""Pieces of a flattened mesh in millimetres: outlines, glued seams split into straight runs, folds.

Reads the flatten stage's artifact (``uv``, ``piece``, ``boundary_edges``, ``loop_offsets``,
``partner_row``, ``fold_edges``, ``fold_angle``). A *seam* is a maximal chain of consecutive glued
loop edges whose partners are consecutive (reversed) in one other loop; each seam gets one ID shown on
both partners. A seam is split at sharp turns into *runs*, the unit a glue tab is built on.

A *crease* is an interior fold edge whose |dihedral| exceeds the crease angle: the only interior edges
scored. Edges bending less are smooth bending (a developable piece rolls between its rulings; paper
follows by itself) and get no score line. Every glued loop edge also carries the signed 3-D dihedral
between its face and its partner's (:func:`boundary_dihedrals`): a glued run that stays joined in the
sheet is scored with it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Piece:
    index: int
    outline: np.ndarray                 # (L,2) loop points in mm, counter-clockwise, piece-local
    rows: np.ndarray                    # (L,) global boundary rows; edge i runs outline[i] -> outline[i+1]
    folds: list = field(default_factory=list)   # creases: [(segment (2,2), signed dihedral rad)]
    edge_dihedral: np.ndarray | None = None      # (L,) signed 3-D dihedral across loop edge i (0: unglued)
    origin: np.ndarray | None = None             # (2,) mm: piece coordinates = uv·k − origin


@dataclass
class Seam:
    id: int                             # 1-based ID printed on both partners
    piece: int
    rows: list[int]                     # loop indices (within ``piece``) in loop order
    partner_piece: int
    partner_rows: list[int]             # loop indices within the partner, in the partner's loop order


def scale_factor(art, fit: float | None, axis: str, factor: float | None) -> float:
    """Millimetres per uv unit: ``factor`` directly, or so the 3-D model's extent along ``axis``
    (x, y, z or the longest) becomes ``fit`` mm. The uv/3-D ratio is measured from the mesh edges, so
    any scale the flatten stage applied is accounted for."""
    if factor is not None:
        return float(factor)
    V, F, uv = np.asarray(art.V), np.asarray(art.F), np.asarray(art.vertex_fields["uv"])
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    l3 = np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1)
    l2 = np.linalg.norm(uv[e[:, 0]] - uv[e[:, 1]], axis=1)
    ok = l3 > 1e-12 * max(l3.max(), 1e-300)
    uv_per_model = float(np.median(l2[ok] / l3[ok])) if ok.any() else 1.0
    extent = np.ptp(V, axis=0)
    ext = float(extent.max() if axis == "longest" else extent["xyz".index(axis)])
    if ext <= 0:
        raise ValueError("the model has zero extent along the fit axis")
    return float(fit) / (ext * uv_per_model)


def boundary_dihedrals(V: np.ndarray, F: np.ndarray, boundary_edges: np.ndarray, partner_row: np.ndarray) -> np.ndarray:
    """``(nb,)`` signed dihedral angle (rad, mountain > 0) across each glued boundary edge: between the
    3-D face left of the directed edge ``a → b`` and the face of its partner row, with the convention
    of :func:`pipeline.geometry.core.quantities.dihedral_angles` (``atan2(t · (N0 × N1), N0 · N1)``,
    ``t`` along ``a → b``); 0 for unglued rows."""
    from pipeline.geometry.core.quantities import face_normals

    V, F = np.asarray(V, np.float64), np.asarray(F, np.int64)
    be, prow = np.asarray(boundary_edges, np.int64).reshape(-1, 2), np.asarray(partner_row, np.int64)
    out = np.zeros(len(be))
    if not len(be) or not len(F):
        return out
    n = len(V)
    he = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    key = he[:, 0] * n + he[:, 1]
    order = np.argsort(key, kind="stable")
    rk = be[:, 0] * n + be[:, 1]
    pos = np.clip(np.searchsorted(key[order], rk), 0, len(key) - 1)
    face = np.where(key[order][pos] == rk, order[pos] % len(F), -1)
    ok = (prow >= 0) & (face >= 0)
    ok[ok] &= face[prow[ok]] >= 0
    if not ok.any():
        return out
    N = face_normals(V, F)
    n0, n1 = N[face[ok]], N[face[prow[ok]]]
    t = V[be[ok, 1]] - V[be[ok, 0]]
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-300)
    out[ok] = np.arctan2(np.einsum("ij,ij->i", t, np.cross(n0, n1)), np.einsum("ij,ij->i", n0, n1))
    return out


def extract_pieces(art, k: float, crease_deg: float) -> tuple[list[Piece], list[Seam]]:
    """Pieces (scaled by ``k`` mm per uv unit, translated so each piece's bounds start at 0) with their
    creases (fold edges with |dihedral| > ``crease_deg``) and glued-edge dihedrals, and the seams."""
    uv = np.asarray(art.vertex_fields["uv"], dtype=np.float64) * k
    be = np.asarray(art.arrays["boundary_edges"])
    off = np.asarray(art.arrays["loop_offsets"])
    prow = np.asarray(art.arrays["partner_row"])
    bpiece = np.asarray(art.arrays["boundary_piece"])
    P = len(off) - 1
    pieces = []
    for p in range(P):
        loop = uv[be[off[p]:off[p + 1], 0]]
        pieces.append(Piece(index=p, outline=loop, rows=np.arange(off[p], off[p + 1])))
    shift = [pc.outline.min(axis=0) for pc in pieces]
    dihedral = boundary_dihedrals(art.V, art.F, be, prow)
    for pc in pieces:
        pc.outline = pc.outline - shift[pc.index]
        pc.origin = shift[pc.index]
        pc.edge_dihedral = dihedral[pc.rows]

    # creases: interior edges bending more than the crease angle, in the piece of their vertices
    F = np.asarray(art.F)
    vpiece = np.full(len(uv), -1, dtype=np.int64)
    vpiece[F.ravel()] = np.repeat(np.asarray(art.face_fields["piece"]), 3)
    fe = np.asarray(art.arrays["fold_edges"]).reshape(-1, 2)
    fa = np.asarray(art.arrays["fold_angle"]).reshape(-1)
    keep = np.abs(fa) > np.radians(crease_deg)
    for (a, b), ang in zip(fe[keep], fa[keep]):
        p = int(vpiece[a])
        if p >= 0:
            pieces[p].folds.append((np.array([uv[a], uv[b]]) - shift[p], float(ang)))

    # seams: maximal chains of glued rows whose partners run backwards through one partner loop
    def loop_index(r):
        return int(r - off[bpiece[r]])

    def continues(r_prev, r):
        q0, q1 = prow[r_prev], prow[r]
        if q0 < 0 or q1 < 0 or bpiece[q0] != bpiece[q1] or q0 == r:
            return False  # unglued, another partner loop, or the tip of a slit (the chain would fold back)
        n = off[bpiece[q1] + 1] - off[bpiece[q1]]
        return loop_index(q0) == (loop_index(q1) + 1) % n

    assigned = np.zeros(len(be), dtype=bool)
    seams: list[Seam] = []
    for p in range(P):
        rows = list(range(off[p], off[p + 1]))
        n = len(rows)
        cont = [continues(rows[i - 1], rows[i]) for i in range(n)]
        start = next((i for i in range(n) if not cont[i]), 0)
        order = [rows[(start + i) % n] for i in range(n)]
        chains, cur = [], []
        for r in order:
            if prow[r] < 0:
                if cur:
                    chains.append(cur)
                cur = []
                continue
            if cur and not continues(cur[-1], r):
                chains.append(cur)
                cur = []
            cur.append(r)
        if cur:
            chains.append(cur)
        for chain in chains:
            chain = [r for r in chain if not assigned[r]]
            if not chain:
                continue
            partner = [int(prow[r]) for r in reversed(chain)]
            assigned[chain] = True
            assigned[partner] = True
            q = int(bpiece[partner[0]])
            seams.append(Seam(id=len(seams) + 1, piece=p, rows=[loop_index(r) for r in chain],
                              partner_piece=q, partner_rows=[loop_index(r) for r in partner]))
    return pieces, seams


def chain_points(piece: Piece, loop_rows: list[int]) -> np.ndarray:
    """Points of consecutive loop edges ``loop_rows`` (loop indices) of ``piece``: (len+1, 2)."""
    L = len(piece.outline)
    idx = [r % L for r in loop_rows] + [(loop_rows[-1] + 1) % L]
    return piece.outline[idx]


def split_runs(pts: np.ndarray, tolerance: float) -> list[tuple[int, int]]:
    """Split a chain (k+1 points) into runs that stay within ``tolerance`` of their chord
    (Douglas–Peucker): [(first edge, last edge + 1)]. A zig-zag seam gets few long runs, not one per edge."""
    def split(a, b):
        if b - a <= 1:
            return [(a, b)]
        p, q = pts[a], pts[b]
        d = q - p
        L = float(np.hypot(*d))
        rel = pts[a + 1:b] - p
        dist = np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0]) / L if L > 0 else np.hypot(rel[:, 0], rel[:, 1])
        i = int(np.argmax(dist))
        if dist[i] <= tolerance:
            return [(a, b)]
        return split(a, a + 1 + i) + split(a + 1 + i, b)

    return split(0, len(pts) - 1)
