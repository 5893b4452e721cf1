"""Laying flattened pieces out in the plane: each piece rotated to its principal axes, then the pieces
placed side by side in shelves (rows)."""

from __future__ import annotations

import numpy as np

__all__ = ["shelf_layout"]


def shelf_layout(uv, F, piece, P: int, gap_rel: float) -> tuple[np.ndarray, np.ndarray]:
    """Lay the ``P`` pieces of a flattening out side by side.

    Inputs: ``uv`` (n,2) plane positions, ``F`` (m,3), ``piece`` (m,) face -> piece 0..P−1, ``gap_rel``
    the gap between pieces relative to the largest piece extent.

    Each piece is centred and rotated by the eigenvectors ``R`` of ``XᵀX`` (``X`` its centred vertex
    positions; largest eigenvalue first, ``det R = +1``) so its principal axis is horizontal. The
    pieces are then placed left to right in rows no wider than
    ``max(1.3·√(Σ(w_p + gap)·Σ(h_p + gap)), max w_p)``, each row starting ``gap`` above the tallest
    piece of the previous one.

    Returns ``(uv_laid (n,2), offsets (P,2))``, the offset being the translation applied to each piece
    after its rotation.
    """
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
