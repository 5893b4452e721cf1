"""Penalties the develop flow adds to the developability energy, each ``(E, G (n,3))`` like the
energies: the orientation penalty (face normals stay in a cone around reference directions) and the
defect penalty (truncated K² or smoothed |K| of the angle defect (7.1)); the per-face reference
directions the orientation penalty and the snap compare against; and the row scatter they share.
"""

from __future__ import annotations

import numpy as np

from pipeline.geometry.core.quantities import corner_angles, cross, row_norms
from pipeline.geometry.developable.defect import angle_defect_all, corner_angle_gradients

__all__ = ["add_rows", "face_references", "orientation_penalty", "defect_penalty"]


def add_rows(G: np.ndarray, index: np.ndarray, values: np.ndarray) -> None:
    """In place ``G[index[r]] += values[r]`` for every row r (``G (n,c)``, ``values (k,c)``), repeated
    indices summed, one ``bincount`` per column."""
    for d in range(G.shape[1]):
        G[:, d] += np.bincount(index, weights=values[:, d], minlength=len(G))


def face_references(F: np.ndarray, Rv: np.ndarray) -> np.ndarray:
    """Per-face reference direction ``(m,3)``: the normalised sum of its vertices' reference normals
    ``Rv (n,3)``."""
    R = Rv[F].sum(axis=1)
    return R / np.maximum(row_norms(R)[:, None], 1e-300)


def orientation_penalty(X: np.ndarray, F: np.ndarray, R: np.ndarray, cos_limit: float, weight: float):
    """w Σ_f max(0, cos α − N_f·R_f)²: zero while every face normal N_f stays within α of its
    reference direction R_f (``R (m,3)``, the input's normal there; ``cos_limit`` = cos α), quadratic
    beyond. Scale-invariant, like the developability energies. Returns (E, G (n,3)).

    ∂(N·R)/∂n = (R − (N·R) N)/|n| for n = e1 × e2 (e1 = x_b − x_a, e2 = x_c − x_a), hence with
    u = ∂E/∂n: ∇_b = e2 × u, ∇_c = u × e1, ∇_a = −∇_b − ∇_c.
    """
    a, b, c = (np.take(X, F[:, i], axis=0) for i in range(3))
    e1, e2 = b - a, c - a
    n = cross(e1, e2)
    ln = np.maximum(row_norms(n), 1e-300)
    N = n / ln[:, None]
    s = (N * R).sum(axis=1)
    viol = np.maximum(cos_limit - s, 0.0)
    E = weight * float(viol @ viol)
    G = np.zeros_like(X)
    k = np.flatnonzero(viol > 0)
    if k.size:
        u = (-2.0 * weight * viol[k] / ln[k])[:, None] * (R[k] - s[k, None] * N[k])
        gb, gc = cross(e2[k], u), cross(u, e1[k])
        for col, gv in ((1, gb), (2, gc), (0, -(gb + gc))):
            add_rows(G, F[k, col], gv)
    return E, G


def defect_penalty(X: np.ndarray, F: np.ndarray, mask: np.ndarray, cutoff: float, weight: float,
                   smoothing: float = 0.0):
    """w Σ_v min(K_v², τ²) over the vertices in ``mask (n,)`` (K = angle defect (7.1), τ = ``cutoff``).

    A truncated quadratic: vertices that are nearly developable (|K| < τ) are pulled to K = 0,
    seam and cone vertices (|K| ≥ τ) feel nothing, so the curvature the surface must keep
    (Gauss–Bonnet) collects on the seams instead of being spread out. With ``smoothing`` δ > 0 the
    quadratic is replaced by the smoothed absolute value φ(K) = √(K² + δ²) − δ (truncated at φ(τ)
    likewise): L1-like, it keeps pulling |K| ≪ τ to exactly 0 where the quadratic's pull fades
    with K. Returns (E, G (n,3)); G = Σ_corners ∂E/∂θ ∇θ with the angle gradients (C.3) of
    :func:`~pipeline.geometry.developable.defect.corner_angle_gradients` (∂K_v/∂θ_v = −1).
    """
    K = np.where(mask, angle_defect_all(X, F, corner_angles(X, F)), 0.0)
    active = np.abs(K) < cutoff
    if smoothing > 0:
        root = np.sqrt(K * K + smoothing * smoothing)
        cap = np.sqrt(cutoff * cutoff + smoothing * smoothing) - smoothing
        E = weight * float(np.sum(np.where(active, root - smoothing, cap)[mask]))
        dK = np.where(active & mask, weight * K / root, 0.0)
    else:
        E = weight * float(np.sum(np.where(active, K * K, cutoff * cutoff)[mask]))
        dK = np.where(active & mask, 2.0 * weight * K, 0.0)  # ∂E/∂K_v
    dtheta = -dK[F]  # ∂E/∂θ at each corner (K = 2π − Σθ)
    G = np.zeros_like(X)
    if not np.any(dtheta):
        return E, G
    Gj, Gk = corner_angle_gradients(X, F)
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        gj, gk, w = Gj[:, i], Gk[:, i], dtheta[:, i:i + 1]
        for col, gv in ((F[:, i], -(gj + gk) * w), (F[:, j], gj * w), (F[:, k], gk * w)):
            add_rows(G, col, gv)
    return E, G
