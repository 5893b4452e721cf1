"""Bend guides: short faint segments along the rulings of the pieces, so a person sees which way a
piece rolls where it bends smoothly (no score line there: paper is rolled, not folded).

The develop stage's per-vertex ``ruling`` direction (3-D, a line field: sign free) is carried by the
flatten artifact. Each face maps it into the plane with its own affine map ``J`` (2×3, ``uv = J x`` on
the face plane: ``J = [u1 u2] (M^T M)^-1 M^T`` with ``M = [e1 e2]`` the 3-D edge vectors from corner 0
and ``u1, u2`` their uv images). One guide is drawn per cell of a square grid over each piece (the
face nearest the cell centre) where the face bends: one of its edges has a dihedral above
``min_bend`` and below the crease angle (creases are scored instead). The guides are drawn on their
own layer, never cut.
"""

from __future__ import annotations

import numpy as np


def face_rulings(V: np.ndarray, F: np.ndarray, uv: np.ndarray, ruling: np.ndarray) -> np.ndarray:
    """``(m,2)`` unit ruling direction of each face in the plane (zeros where it is undefined): the
    corner rulings sign-aligned with corner 0's and averaged, projected on the face plane, mapped by the
    face's affine map (module docstring)."""
    V, F, uv, R = (np.asarray(a, np.float64) for a in (V, F, uv, ruling))
    F = F.astype(np.int64)
    r = R[F]                                                    # (m,3,3) corner rulings
    sign = np.where(np.einsum("mij,mj->mi", r, r[:, 0]) < 0, -1.0, 1.0)
    r = (r * sign[:, :, None]).sum(axis=1)                      # (m,3)
    M = np.stack([V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]], axis=2)      # (m,3,2)
    U = np.stack([uv[F[:, 1]] - uv[F[:, 0]], uv[F[:, 2]] - uv[F[:, 0]]], axis=2)  # (m,2,2)
    G = np.einsum("mki,mkj->mij", M, M)
    det = G[:, 0, 0] * G[:, 1, 1] - G[:, 0, 1] ** 2
    ok = det > 1e-300
    Ginv = np.zeros_like(G)
    Ginv[ok] = np.linalg.inv(G[ok])
    J = U @ Ginv @ np.transpose(M, (0, 2, 1))                   # (m,2,3); J·n = 0 for the face normal
    d = np.einsum("mij,mj->mi", J, r)
    L = np.linalg.norm(d, axis=1, keepdims=True)
    return np.divide(d, L, out=np.zeros_like(d), where=(L > 1e-12) & ok[:, None])


def face_bending(F: np.ndarray, fold_edges: np.ndarray, fold_angle: np.ndarray, crease: float) -> np.ndarray:
    """``(m,)`` the largest |dihedral| (rad) over each face's edges that bend but are not creases
    (|angle| ≤ ``crease``); 0 for faces without such an edge."""
    F = np.asarray(F, np.int64)
    fe = np.asarray(fold_edges, np.int64).reshape(-1, 2)
    fa = np.abs(np.asarray(fold_angle, np.float64).reshape(-1))
    keep = fa <= crease
    fe, fa = np.sort(fe[keep], axis=1), fa[keep]
    n = int(F.max()) + 1 if len(F) else 0
    out = np.zeros(len(F))
    if not len(fe):
        return out
    key = fe[:, 0] * n + fe[:, 1]
    order = np.argsort(key)
    for j in range(3):
        e = np.sort(F[:, [j, (j + 1) % 3]], axis=1)
        k = e[:, 0] * n + e[:, 1]
        pos = np.clip(np.searchsorted(key[order], k), 0, len(key) - 1)
        hit = key[order][pos] == k
        out = np.maximum(out, np.where(hit, fa[order][pos], 0.0))
    return out


def bend_guides(art, k: float, pieces, polys: list, crease: float, spacing: float,
                min_bend: float = np.radians(1.0)) -> list[list[np.ndarray]]:
    """Per piece, the guide segments (each (2,2), piece coordinates in mm): for each ``spacing`` mm grid
    cell of the piece, at the centroid of the face nearest the cell centre if it bends (module
    docstring) and has a ruling, a segment ``0.6·spacing`` long along the ruling, kept when it lies inside
    the piece's polygon ``polys[p]``. Empty lists when the artifact has no ``ruling`` field."""
    from shapely import contains_xy

    out: list[list[np.ndarray]] = [[] for _ in pieces]
    if "ruling" not in art.vertex_fields or not len(pieces):
        return out
    F = np.asarray(art.F, np.int64)
    uv = np.asarray(art.vertex_fields["uv"], np.float64) * k
    d = face_rulings(art.V, F, uv, art.vertex_fields["ruling"])
    bend = face_bending(F, art.arrays["fold_edges"], art.arrays["fold_angle"], crease)
    piece = np.asarray(art.face_fields["piece"], np.int64)
    origin = np.array([pc.origin for pc in pieces])
    c = uv[F].mean(axis=1) - origin[piece]                      # face centroids, piece coordinates
    cell = np.floor(c / spacing).astype(np.int64)
    dist = np.linalg.norm(c - (cell + 0.5) * spacing, axis=1)
    cid = (piece * 1_000_003 + cell[:, 0]) * 1_000_003 + cell[:, 1]
    order = np.lexsort((dist, cid))
    first = order[np.r_[True, cid[order][1:] != cid[order][:-1]]]
    first = first[(bend[first] > min_bend) & (np.abs(d[first]).sum(axis=1) > 0)]
    half = 0.3 * spacing
    for f in np.sort(first):
        p = int(piece[f])
        seg = np.array([c[f] - half * d[f], c[f] + half * d[f]])
        if contains_xy(polys[p], seg[:, 0], seg[:, 1]).all():
            out[p].append(seg)
    return out
