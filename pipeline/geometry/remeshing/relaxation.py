"""Vertex moves of the remesher: tangential relaxation, projection back onto the reference
surface, guarded moves, and the boundary corners that never move.

* **relax** (:func:`relax_tangential`) — tangential area-weighted centroid smoothing (boundary
  vertices slide along the boundary, locked corners stay; damped on creases, rims and tips),
  followed by exact projection onto the reference surface (interior vertices) or the reference
  boundary polyline (boundary vertices) (:class:`ReferenceSurface`, see
  :mod:`pipeline.geometry.core.distance`);
* a move is kept only where no face normal turns too far (:func:`safe_move`);
* corners of the reference boundary at the length scale of the mesh (:func:`boundary_corners`)
  are snapped onto and locked (:func:`assign_corners`).

Python-level loops run over boundary loops and their few corner candidates, never over vertices
or faces.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from pipeline.geometry.core.distance import MeshDistance, SegmentDistance
from pipeline.geometry.core.quantities import face_normals_unnormalized
from pipeline.geometry.core.topology import boundary_edges, boundary_loops
from pipeline.geometry.remeshing.edits import EdgeTopology

__all__ = ["boundary_corners", "relax_tangential", "ReferenceSurface", "safe_move", "assign_corners"]


def _boundary_halfedges(F: np.ndarray, T: EdgeTopology) -> np.ndarray:
    """Boundary edges as oriented ``(src, dst)`` rows (face orientation), read off the batch's edge
    tables (:func:`~pipeline.geometry.core.topology.boundary_edges` would rebuild them)."""
    be = np.flatnonzero(T.bedge)
    f = T.ef[be, 0]
    i = T.ec[be, 0]
    return np.stack([F[f, (i + 1) % 3], F[f, (i + 2) % 3]], 1)


def boundary_corners(V: np.ndarray, F: np.ndarray, scale: float, angle_deg: float) -> np.ndarray:
    """Boundary vertices that are corners at length scale ``scale``.

    The turning angle of a boundary vertex is measured between the chords to the boundary points
    at arc length ``scale`` before and after it (so scan noise below ``scale`` is ignored); a
    corner is a vertex whose turning angle exceeds ``angle_deg`` and is the largest within arc
    length ``scale`` on either side and turns by more than twice the loop's median turning angle
    (a small round hole turns strongly everywhere and has no corners). Returns vertex indices.
    """
    out = []
    for loop in boundary_loops(F):
        P = V[loop]
        nl = len(loop)
        seg = np.linalg.norm(np.roll(P, -1, 0) - P, axis=1)
        per = seg.sum()
        if nl < 3 or per <= 0:
            continue
        s = np.concatenate([[0.0], np.cumsum(seg)])  # arc length at loop[i], s[nl] = per
        sc = min(scale, per / 3.0)

        def at(t):
            t = np.mod(t, per)
            j = np.clip(np.searchsorted(s, t, side="right") - 1, 0, nl - 1)
            lam = (t - s[j]) / np.maximum(seg[j], 1e-300)
            return P[j] + lam[:, None] * (P[(j + 1) % nl] - P[j])

        def turning(t, X):        # degrees between the chords to the points at arc ±sc
            a, b = X - at(t - sc), at(t + sc) - X
            cosang = np.einsum("ij,ij->i", a, b) / np.maximum(
                np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300)
            return np.degrees(np.arccos(np.clip(cosang, -1, 1)))

        turn = turning(s[:nl], P)
        # a corner turns much more than the loop does on average at this scale (a small round hole
        # turns by a lot everywhere and has no corners); the average is taken along the loop's length,
        # at points every half scale, not over its vertices: a coarse polygon (a two-triangle square)
        # has nothing but corners for vertices
        ts = np.linspace(0.0, per, max(nl, int(np.ceil(2.0 * per / sc))), endpoint=False)
        cand = np.flatnonzero((turn > angle_deg) & (turn > 2.0 * np.median(turning(ts, at(ts)))))
        # non-maximum suppression within +-scale (loops are short: this Python loop runs over the
        # few corner candidates of one loop, not over mesh vertices)
        keep = []
        for j in cand[np.lexsort((cand, -turn[cand]))].tolist():
            dj = np.abs(s[:nl][keep] - s[j]) if keep else np.zeros(0)
            dj = np.minimum(dj, per - dj)
            if not keep or dj.min() > sc:
                keep.append(j)
        out.extend(loop[keep].tolist())
    return np.asarray(sorted(out), dtype=np.int64)


def relax_tangential(V, F, flags, T, lam=1.0, feature_deg=40.0):
    """Relaxed positions ``(n,3)``: each interior vertex moves by ``lam`` times the tangential part
    of ``c_v − x_v``, ``c_v`` the area-weighted mean of its faces' centroids (tangent plane from the
    area-weighted vertex normal), damped linearly from 1 (every face normal around it within
    ``feature_deg / 2`` of the vertex normal) to 0 (one beyond ``feature_deg``: creases, rims,
    tips); each boundary vertex moves along the chord between its two boundary neighbours towards
    their midpoint. Vertices with ``flags`` set stay. ``T`` is the :class:`~.edits.EdgeTopology` of
    ``F``. No projection (see :class:`ReferenceSurface`)."""
    n = len(V)
    P = V[F]
    fn = face_normals_unnormalized(V, F)
    fa = 0.5 * np.linalg.norm(fn, axis=1)
    cen = P.mean(axis=1)
    w = np.bincount(F.ravel(), weights=np.repeat(fa, 3), minlength=n)
    q = np.stack([np.bincount(F.ravel(), weights=np.repeat(fa * cen[:, k], 3), minlength=n) for k in range(3)], 1)
    q /= np.maximum(w, 1e-300)[:, None]
    vn = np.stack([np.bincount(F.ravel(), weights=np.repeat(fn[:, k], 3), minlength=n) for k in range(3)], 1)
    vn /= np.maximum(np.linalg.norm(vn, axis=1), 1e-300)[:, None]
    d = q - V
    d -= np.einsum("ij,ij->i", d, vn)[:, None] * vn
    # damp the step on creases, rims and tips (large spread of the face normals around the
    # vertex): sliding there and re-projecting erodes thin features (bunny ears)
    fu = fn / np.maximum(np.linalg.norm(fn, axis=1), 1e-300)[:, None]
    cdev = np.ones(n)
    np.minimum.at(cdev, F.ravel(), np.einsum("ij,ij->i", np.repeat(fu, 3, axis=0), vn[F.ravel()]))
    c_lo, c_hi = math.cos(math.radians(feature_deg)), math.cos(math.radians(0.5 * feature_deg))
    damp = np.clip((cdev - c_lo) / (c_hi - c_lo), 0.0, 1.0)
    Vn = V + (lam * damp)[:, None] * d
    # boundary: move towards the midpoint of the two boundary neighbours, along the tangent
    H = _boundary_halfedges(F, T)
    if len(H):
        nxt = np.full(n, -1)
        prv = np.full(n, -1)
        nxt[H[:, 0]] = H[:, 1]
        prv[H[:, 1]] = H[:, 0]
        b = np.flatnonzero(T.bvert)
        b = b[(nxt[b] >= 0) & (prv[b] >= 0)]
        t = V[nxt[b]] - V[prv[b]]
        t /= np.maximum(np.linalg.norm(t, axis=1), 1e-300)[:, None]
        db = 0.5 * (V[nxt[b]] + V[prv[b]]) - V[b]
        Vn[b] = V[b] + lam * np.einsum("ij,ij->i", db, t)[:, None] * t
    lock = flags.astype(bool)
    Vn[lock] = V[lock]
    return Vn


class ReferenceSurface:
    """The surface ``(V0, F0)`` remeshing projects back onto, with its distance trees built once
    (:class:`~pipeline.geometry.core.distance.MeshDistance` for the surface,
    :class:`~pipeline.geometry.core.distance.SegmentDistance` for its boundary polyline)."""

    def __init__(self, V0, F0):
        self.V0, self.F0 = V0, F0
        self.surf = MeshDistance(V0, F0)
        B = boundary_edges(F0)
        self.bd = SegmentDistance(V0, B) if len(B) else None

    def project(self, V, bvert, flags):
        """``V`` with interior vertices (``~bvert``) moved to their closest point on the surface and
        boundary vertices without ``flags`` to their closest point on the boundary polyline."""
        out = V.copy()
        inner = np.flatnonzero(~bvert)
        if len(inner):
            out[inner] = self.surf.query(V[inner])[0]
        bd = np.flatnonzero(bvert & ~flags.astype(bool))
        if len(bd) and self.bd is not None:
            out[bd] = self.bd.query(V[bd])[0]
        return out


def safe_move(V_old, V_new, F, cos_min=0.0, fallback=None, max_rounds=8):
    """Move vertices to ``V_new`` except where a face normal would turn by more than
    ``acos(cos_min)``. The vertices of such faces step back through a short list of candidate
    positions: ``fallback`` (e.g. the projection of the unrelaxed position), then points at 1/2 and
    1/4 of the way from ``V_old`` to it (a vertex far off the reference, e.g. on a triangle that
    bridges a crevice, thus descends over the iterations instead of staying put), then ``V_old``."""
    n_old = face_normals_unnormalized(V_old, F)
    V_old = np.asarray(V_old)
    fb = V_new if fallback is None else fallback
    cands = [V_new, fb, 0.5 * (V_old + fb), 0.75 * V_old + 0.25 * fb, V_old]
    stage = np.zeros(len(V_old), dtype=np.int64)
    Vn = V_new.copy()
    la = np.linalg.norm(n_old, axis=1)
    for _ in range(max_rounds):
        n_new = face_normals_unnormalized(Vn, F)
        c = np.einsum("ij,ij->i", n_old, n_new)
        bad = c <= cos_min * la * np.linalg.norm(n_new, axis=1)
        if not bad.any():
            break
        vb = np.unique(F[bad].ravel())
        stage[vb] = np.minimum(stage[vb] + 1, len(cands) - 1)
        for s_ in range(1, len(cands)):
            sel = vb[stage[vb] == s_]
            Vn[sel] = cands[s_][sel]
    else:
        n_new = face_normals_unnormalized(Vn, F)
        bad = np.einsum("ij,ij->i", n_old, n_new) <= cos_min * la * np.linalg.norm(n_new, axis=1)
        if bad.any():
            vb = np.unique(F[bad].ravel())
            Vn[vb] = V_old[vb]
    return Vn


def assign_corners(V, F, T, corners_xyz):
    """Flag (and snap) the boundary vertex nearest to each reference corner position."""
    flags = np.zeros(len(V), dtype=np.int8)
    if corners_xyz is None or len(corners_xyz) == 0:
        return V, flags
    b = np.flatnonzero(T.bvert)
    if len(b) == 0:
        return V, flags
    _, j = cKDTree(V[b]).query(corners_xyz)
    V = V.copy()
    V[b[j]] = corners_xyz
    flags[b[j]] = 1
    return V, flags
