"""Least-squares conformal maps (Lévy et al. 2002) of every disk piece of a cut mesh, the baseline
of the flatten stage: conformal energy ``½ xᵀ blkdiag(A, A) x − Area(x)`` with one boundary edge per
piece pinned, then the least-squares scale to the 3-D edge lengths."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from pipeline.geometry.core.topology import unique_edges
from pipeline.geometry.operators.laplacian import cotan_laplacian
from pipeline.geometry.parameterization.pieces import PieceLayout, piece_layout

__all__ = ["lscm_flatten"]


def lscm_flatten(V, F, source=None, layout: PieceLayout | None = None) -> tuple[np.ndarray, dict]:
    """Least-squares conformal map of every piece: minimise ``½ xᵀ blkdiag(A,A) x − Area(x)`` with the
    first boundary edge of each piece pinned at (0,0)–(l,0), then each piece scaled by the factor that
    best matches its 3-D edge lengths (least squares). Returns ``(uv, info)`` (``info["layout"]``)."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    n = len(V)
    lay = piece_layout(F, n, source) if layout is None else layout
    A = (-cotan_laplacian(V, F)).tocsr()
    a, b = lay.bedges[:, 0], lay.bedges[:, 1]
    # Area = ½ Σ (u_a v_b − u_b v_a) over boundary edges, as a symmetric form on x = [u; v]
    r = np.concatenate([a, n + b, b, n + a])
    c = np.concatenate([n + b, a, n + a, b])
    vals = np.concatenate([np.full(len(a), 0.25), np.full(len(a), 0.25),
                           np.full(len(a), -0.25), np.full(len(a), -0.25)])
    Qa = sp.coo_matrix((vals, (r, c)), shape=(2 * n, 2 * n))
    Q = (0.5 * sp.block_diag([A, A]) - Qa).tocsr()
    pins, pos = [], []
    for p in range(lay.n_pieces):
        L = lay.loops[p]
        pins += [L[0], L[1]]
        pos += [(0.0, 0.0), (float(np.linalg.norm(V[L[1]] - V[L[0]])), 0.0)]
    pins = np.asarray(pins, dtype=np.int64)
    pos = np.asarray(pos)
    fixed = np.concatenate([pins, pins + n])
    xfix = np.concatenate([pos[:, 0], pos[:, 1]])
    free = np.ones(2 * n, dtype=bool)
    free[fixed] = False
    fi = np.flatnonzero(free)
    x = np.zeros(2 * n)
    x[fixed] = xfix
    Qff = Q[fi][:, fi].tocsc()
    x[fi] = spla.splu(Qff).solve(-(Q[fi][:, fixed] @ xfix))
    uv = np.stack([x[:n], x[n:]], axis=1)
    # per piece, the scale that best matches the 3-D edge lengths (a conformal map is only defined up
    # to a similarity; the pinned edge alone would make the scale depend on one triangle)
    E, _ = unique_edges(F)
    l3 = np.linalg.norm(V[E[:, 1]] - V[E[:, 0]], axis=1)
    l2 = np.linalg.norm(uv[E[:, 1]] - uv[E[:, 0]], axis=1)
    vpiece = np.zeros(n, dtype=np.int64)
    vpiece[F.ravel()] = np.repeat(lay.piece, 3)
    ep = vpiece[E[:, 0]]
    scale = (np.bincount(ep, weights=l3 * l2, minlength=lay.n_pieces)
             / np.maximum(np.bincount(ep, weights=l2 * l2, minlength=lay.n_pieces), 1e-300))
    return uv * scale[vpiece][:, None], {"layout": lay}
