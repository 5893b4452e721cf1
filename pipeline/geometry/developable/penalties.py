"""Penalties added to the developability energy in the flow."""

from __future__ import annotations

import numpy as np


def orientation_penalty(X: np.ndarray, F: np.ndarray, R: np.ndarray, cos_limit: float, weight: float):
    """w Σ_f max(0, cos α − N_f·R_f)²: zero while every face normal N_f stays within α of its
    reference direction R_f (the input's normal there), quadratic beyond. Scale-invariant, like
    the developability energies. Returns (E, G (n,3)).

    ∂(N·R)/∂n = (R − (N·R) N)/|n| for n = e1 × e2 (e1 = x_b − x_a, e2 = x_c − x_a), hence with
    u = ∂E/∂n: ∇_b = e2 × u, ∇_c = u × e1, ∇_a = −∇_b − ∇_c.
    """
    a, b, c = X[F[:, 0]], X[F[:, 1]], X[F[:, 2]]
    e1, e2 = b - a, c - a
    n = np.cross(e1, e2)
    ln = np.maximum(np.linalg.norm(n, axis=1), 1e-300)
    N = n / ln[:, None]
    s = (N * R).sum(axis=1)
    viol = np.maximum(cos_limit - s, 0.0)
    E = weight * float(viol @ viol)
    G = np.zeros_like(X)
    hit = np.flatnonzero(viol > 0)
    if hit.size:
        k = hit
        u = (-2.0 * weight * viol[k] / ln[k])[:, None] * (R[k] - s[k, None] * N[k])
        gb, gc = np.cross(e2[k], u), np.cross(u, e1[k])
        for col, gv in ((1, gb), (2, gc), (0, -(gb + gc))):
            idx = F[k, col]
            for j in range(3):
                G[:, j] += np.bincount(idx, weights=gv[:, j], minlength=len(X))
    return E, G


def defect_penalty(X: np.ndarray, F: np.ndarray, interior: np.ndarray, cutoff: float, weight: float,
                    smoothing: float = 0.0):
    """w Σ_v min(K_v², τ²) over interior vertices (K = angle defect (7.1), τ = ``cutoff``).

    With ``smoothing`` δ > 0 the quadratic is replaced by the smoothed absolute value
    φ(K) = √(K² + δ²) − δ (truncated at φ(τ) likewise): L1-like, it keeps pulling |K| ≪ τ to
    exactly 0 where the quadratic's pull fades with K (the flow then stalls at |K| ~ 1e-3..1e-2).

    A truncated quadratic: vertices that are nearly developable (|K| < τ) are pulled to K = 0,
    seam and cone vertices (|K| ≥ τ) feel nothing, so the curvature the surface must keep
    (Gauss–Bonnet) collects on the seams instead of being spread out. Returns (E, G (n,3)).
    Angle gradients (C.3), for a counter-clockwise face (i, j, k) with unit normal N:
    ∇_j θ_i = −N × (x_j − x_i)/|x_j − x_i|², ∇_k θ_i = N × (x_k − x_i)/|x_k − x_i|², ∇_i θ_i = −∇_j θ_i − ∇_k θ_i.
    """
    from pipeline.geometry.core.quantities import corner_angles

    n = len(X)
    theta = corner_angles(X, F)
    K = 2 * np.pi - np.bincount(F.ravel(), weights=theta.ravel(), minlength=n)
    K = np.where(interior, K, 0.0)
    active = np.abs(K) < cutoff
    if smoothing > 0:
        root = np.sqrt(K * K + smoothing * smoothing)
        cap = np.sqrt(cutoff * cutoff + smoothing * smoothing) - smoothing
        E = weight * float(np.sum(np.where(active, root - smoothing, cap)[interior]))
        dK = np.where(active & interior, weight * K / root, 0.0)
    else:
        E = weight * float(np.sum(np.where(active, K * K, cutoff * cutoff)[interior]))
        dK = np.where(active & interior, 2.0 * weight * K, 0.0)  # ∂E/∂K_v
    dtheta = -dK[F]  # ∂E/∂θ at each corner (K = 2π − Σθ)
    G = np.zeros_like(X)
    if not np.any(dtheta):
        return E, G
    a, b, c = X[F[:, 0]], X[F[:, 1]], X[F[:, 2]]
    Nf = np.cross(b - a, c - a)
    Nf /= np.maximum(np.linalg.norm(Nf, axis=1, keepdims=True), 1e-300)
    P = (a, b, c)
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        eij, eik = P[j] - P[i], P[k] - P[i]
        gj = -np.cross(Nf, eij) / (eij * eij).sum(axis=1, keepdims=True)
        gk = np.cross(Nf, eik) / (eik * eik).sum(axis=1, keepdims=True)
        w = dtheta[:, i:i + 1]
        for col, gv in ((F[:, i], -(gj + gk) * w), (F[:, j], gj * w), (F[:, k], gk * w)):
            for d in range(3):
                G[:, d] += np.bincount(col, weights=gv[:, d], minlength=n)
    return E, G


def defect_jacobian(X: np.ndarray, F: np.ndarray):
    """Angle defects K (n,) and their sparse Jacobian J (n, 3n): row v = ∇K_v = −Σ_f ∇θ_v^f (C.3)."""
    import scipy.sparse as sp

    from pipeline.geometry.core.quantities import corner_angles

    n = len(X)
    theta = corner_angles(X, F)
    K = 2 * np.pi - np.bincount(F.ravel(), weights=theta.ravel(), minlength=n)
    a, b, c = X[F[:, 0]], X[F[:, 1]], X[F[:, 2]]
    Nf = np.cross(b - a, c - a)
    Nf /= np.maximum(np.linalg.norm(Nf, axis=1, keepdims=True), 1e-300)
    P = (a, b, c)
    rows, cols, vals = [], [], []
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        eij, eik = P[j] - P[i], P[k] - P[i]
        gj = -np.cross(Nf, eij) / (eij * eij).sum(axis=1, keepdims=True)
        gk = np.cross(Nf, eik) / (eik * eik).sum(axis=1, keepdims=True)
        for col, gv in ((F[:, i], gj + gk), (F[:, j], -gj), (F[:, k], -gk)):  # ∇K = −∇θ
            for d in range(3):
                rows.append(F[:, i])
                cols.append(3 * col + d)
                vals.append(gv[:, d])
    J = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, 3 * n))
    return K, J


def face_references(F: np.ndarray, Rv: np.ndarray) -> np.ndarray:
    """Per-face reference direction: the normalised sum of its vertices' reference normals."""
    R = Rv[F].sum(axis=1)
    return R / np.maximum(np.linalg.norm(R, axis=1, keepdims=True), 1e-300)
