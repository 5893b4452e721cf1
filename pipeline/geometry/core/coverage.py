"""How much of a mesh a set of surface pieces covers, overlaps counted once.

Summing the pieces' areas over the mesh's area overstates the cover wherever pieces overlap each
other (a traced patch laid over another). :func:`covered_share` measures the union instead: points
sampled uniformly by area on the mesh (:func:`area_samples`) count as covered when the closest point
of the pieces lies within a tolerance and inside a piece, not on its outline — a mesh point beside a
piece has its closest point on the piece's outline edge. :func:`quads_covered_by_others` finds the
quads that lie wholly over quads of other, larger groups (a strip laid twice).
"""

from __future__ import annotations

import numpy as np

from pipeline.geometry.core.quantities import face_areas

__all__ = ["COVER_TOLERANCE", "area_samples", "outline_edges", "quad_triangles", "proper_triangles",
           "covered_share", "quads_covered_by_others"]

COVER_TOLERANCE = 5e-3
"""A mesh point is covered by a piece within this share of the mesh's bounding-box diagonal (issue
15's bound on the strip surface's distance from the developed mesh)."""

COVER_SAMPLES = 20_000
"""Mesh points sampled by :func:`covered_share` (standard error of the share at most 0.35 %)."""


def area_samples(V: np.ndarray, F: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """``(n, 3)`` points uniformly distributed by area over the triangles ``(V, F)``: faces drawn with
    probability proportional to their area, then a uniform point of each (folded barycentrics);
    deterministic for a given ``seed``."""
    A = face_areas(V, F)
    rng = np.random.default_rng(seed)
    f = rng.choice(len(F), n, p=A / A.sum())
    r = rng.random((n, 2))
    fold = r.sum(axis=1) > 1
    r[fold] = 1 - r[fold]
    P = V[F[f]]
    return P[:, 0] + r[:, :1] * (P[:, 1] - P[:, 0]) + r[:, 1:] * (P[:, 2] - P[:, 0])


def outline_edges(F: np.ndarray) -> np.ndarray:
    """``(t, 3) bool``: whether the edge of each triangle opposite its corner ``i`` belongs to that
    triangle alone (an outline edge of the pieces ``F``; an edge two triangles share is inside)."""
    from pipeline.geometry.core.topology import unique_edges

    _, fe = unique_edges(F)
    count = np.bincount(fe.ravel(), minlength=int(fe.max()) + 1 if fe.size else 0)
    return count[fe] == 1


def quad_triangles(quads: np.ndarray) -> np.ndarray:
    """``(2s, 3)``: the quads ``(s, 4)`` ``(A_j, B_j, B_{j+1}, A_{j+1})`` as the triangles
    ``(A_j, B_j, B_{j+1})`` and ``(A_j, B_{j+1}, A_{j+1})`` (the split of the strips' quad areas)."""
    quads = np.asarray(quads, np.int64).reshape(-1, 4)
    return np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])


def proper_triangles(PV: np.ndarray, PF: np.ndarray) -> np.ndarray:
    """The triangles ``PF`` over ``PV`` whose area exceeds ``1e-14`` times the square of the points'
    largest extent (a collapsed quad's triangle has no inside to hold a point)."""
    PF = np.asarray(PF, np.int64).reshape(-1, 3)
    if not len(PF):
        return PF
    scale = max(float(np.ptp(PV, axis=0).max()), 1e-300)
    return PF[face_areas(PV, PF) > 1e-14 * scale * scale]


def covered_share(V: np.ndarray, F: np.ndarray, PV: np.ndarray, PF: np.ndarray, tol: float,
                  samples: int = COVER_SAMPLES, seed: int = 0) -> float:
    """Share of the area of the mesh ``(V, F)`` covered by the union of the triangulated pieces
    ``(PV, PF)`` (vertices shared where pieces or their triangles join, so only the pieces' outlines
    are :func:`outline_edges`): a sample point ``x`` (:func:`area_samples`) is covered when its closest
    point ``c`` on the pieces has ``|x − c| ≤ tol`` and lies off the outline edges of its triangle
    (barycentric coordinate of the opposite corner above ``1e-9``). Degenerate piece triangles are
    left out. 0 without pieces. Where pieces overlap, a point whose closest point falls on one piece's
    outline while another piece holds it counts as uncovered: the share errs low there, never high."""
    PV = np.asarray(PV, float)
    PF = proper_triangles(PV, PF)
    if not len(PF) or not len(F):
        return 0.0
    X = area_samples(np.asarray(V, float), np.asarray(F, np.int64), samples, seed)
    return float(np.mean(_inside(PV, PF, outline_edges(PF), X, tol)))


def _inside(PV: np.ndarray, PF: np.ndarray, outline: np.ndarray, X: np.ndarray, tol: float) -> np.ndarray:
    """``(k,) bool``: the points ``X`` whose closest point on the triangles ``(PV, PF)`` lies within
    ``tol`` and off the outline edges ``outline (t,3)`` (:func:`outline_edges`)."""
    from pipeline.geometry.core.distance import MeshDistance

    C, dist, t = MeshDistance(PV, PF).query(X)
    a, b, c = PV[PF[t, 0]], PV[PF[t, 1]], PV[PF[t, 2]]
    e0, e1, d = b - a, c - a, C - a
    d00, d01, d11 = (e0 * e0).sum(1), (e0 * e1).sum(1), (e1 * e1).sum(1)
    d20, d21 = (d * e0).sum(1), (d * e1).sum(1)
    den = d00 * d11 - d01 * d01
    with np.errstate(divide="ignore", invalid="ignore"):
        l1 = (d11 * d20 - d01 * d21) / den
        l2 = (d00 * d21 - d01 * d20) / den
    lam = np.stack([1.0 - l1 - l2, l1, l2], axis=1)
    return (dist <= tol) & ~(outline[t] & ~(lam > 1e-9)).any(axis=1)


def quads_covered_by_others(X: np.ndarray, quads: np.ndarray, group: np.ndarray, tol: float,
                            share: float = 0.9, grid: int = 3) -> np.ndarray:
    """``(s,) bool``: the quads ``X[quads] (s,4,3)`` that lie over other groups' quads. Groups (e.g.
    patches, ``group (s,)``) are taken largest first (quad count, then label); a quad is covered when
    more than ``share`` of its ``grid × grid`` bilinear sample points (with the defaults: all nine) lie
    inside (:func:`_inside`, within ``tol``) the quads accepted from the groups taken before its own;
    the others are accepted.
    A Python loop over the groups (hundreds), each querying the quads accepted so far."""
    X, quads, group = np.asarray(X, float), np.asarray(quads, np.int64), np.asarray(group, np.int64)
    out = np.zeros(len(quads), dtype=bool)
    if not len(quads):
        return out
    s = (np.arange(grid) + 0.5) / grid
    S, T = [a.ravel() for a in np.meshgrid(s, s, indexing="ij")]
    w = np.stack([(1 - S) * (1 - T), (1 - S) * T, S * T, S * (1 - T)], axis=1)       # (g², 4)
    labels, counts = np.unique(group, return_counts=True)
    by_group = np.argsort(group, kind="stable")                   # each group's quads, in order
    start = np.concatenate([[0], np.cumsum(counts)])
    accepted = np.zeros((0, 3), dtype=np.int64)
    for k in np.lexsort((labels, -counts)).tolist():
        mine = by_group[start[k]:start[k + 1]]
        if len(accepted):
            P = np.einsum("kc,qcj->qkj", w, X[quads[mine]]).reshape(-1, 3)
            inside = _inside(X, accepted, outline_edges(accepted), P, tol).reshape(len(mine), -1)
            hit = inside.mean(axis=1) > share
            out[mine[hit]] = True
            mine = mine[~hit]
        accepted = np.concatenate([accepted, proper_triangles(X, quad_triangles(quads[mine]))])
    return out
