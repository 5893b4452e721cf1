"""Gauss image thinning (after Binninger, Verhoeven, Herholz and Sorkine-Hornung, SGP 2021), as a
round type of the develop schedule: thin every vertex star's Gauss image onto a great circle.

One iteration (:func:`thinning_step`):

1. per interior vertex v off the seams, the best-fit great circle of its star's normals (pole u_v,
   :func:`~.hinge.star_planes`; Theorem 7.1: the star is a hinge when its normals lie on it);
2. per face f, the target normal T_f: the mean of N_f's projections onto the great circles of its
   corner vertices, N_f − (N_f·u_v) u_v, counting only vertices whose circle passes within
   ``radius`` of N_f (a face across a crease from v keeps its normal for v), normalised;
3. the positions that best realise the targets: the sparse least-squares problem
   Σ_f A_f Σ_{edges ab of f} ((x_b − x_a)·T_f)² / l̄²  +  μ Σ_v a_v |x_v − x_v⁰|² / l̄²  (+ fidelity)
   (an edge lies in the face plane of normal T_f when its dot product with T_f vanishes; l̄ the mean
   edge length, a_v the barycentric areas over their sum, so the balance is scale-free), solved by
   conjugate gradients; then the step is withdrawn where it would damage a face, and the small
   angles are repaired as after every flow step (§7.3.1).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from pipeline.geometry.core.quantities import face_areas, face_normals, vertex_areas
from pipeline.geometry.developable.defect import interior_vertex_mask
from pipeline.geometry.developable.fidelity import Anchor, pull_gauss_newton
from pipeline.geometry.developable.guard import FoldGuard
from pipeline.geometry.developable.hinge import star_planes
from pipeline.geometry.developable.hinge_finish import damage_free_trial
from pipeline.geometry.developable.penalties import face_references

__all__ = ["target_normals", "normal_fitting_system", "thinning_step"]


def target_normals(N: np.ndarray, F: np.ndarray, U: np.ndarray, active: np.ndarray, radius: float) -> np.ndarray:
    """``(m,3)`` unit target normals: per face the normalised mean of the projections of ``N_f`` onto
    the great circles (poles ``U (n,3)``) of its ``active`` corner vertices whose circle lies within
    ``radius`` (rad) of N_f; faces with no such vertex keep N_f."""
    total = np.zeros_like(N)
    count = np.zeros(len(F))
    limit = np.sin(radius)
    for c in range(3):
        u = U[F[:, c]]
        d = np.einsum("ij,ij->i", N, u)
        use = active[F[:, c]] & (np.abs(d) < limit)
        total[use] += N[use] - d[use, None] * u[use]
        count[use] += 1
    T = np.where(count[:, None] > 0, total, N)
    return T / np.maximum(np.linalg.norm(T, axis=1, keepdims=True), 1e-300)


def normal_fitting_system(X: np.ndarray, F: np.ndarray, T: np.ndarray, proximity: float) -> tuple[sp.csr_matrix, np.ndarray]:
    """The normal equations ``(H (3n×3n), b (3n,))`` of step 3 of the module docstring (without the
    fidelity): Σ_f w_f Σ_ab ((x_b − x_a)·T_f)² + μ Σ_v a_v |x_v − X_v|², w_f = A_f / (ΣA · l̄²)."""
    n = len(X)
    A = face_areas(X, F)
    edges = np.concatenate([X[F[:, 1]] - X[F[:, 0]], X[F[:, 2]] - X[F[:, 1]], X[F[:, 0]] - X[F[:, 2]]])
    l2 = float((edges * edges).sum(axis=1).mean())
    w = A / (A.sum() * l2)
    P = (w[:, None, None] * T[:, :, None] * T[:, None, :]).reshape(-1, 9)
    ii, jj = np.meshgrid(np.arange(3), np.arange(3), indexing="ij")
    rows, cols, vals = [], [], []
    for a_c, b_c in ((0, 1), (1, 2), (2, 0)):
        a, b = F[:, a_c], F[:, b_c]
        for p, q, s in ((a, a, 1.0), (b, b, 1.0), (a, b, -1.0), (b, a, -1.0)):
            rows.append((3 * p[:, None] + ii.ravel()).ravel())
            cols.append((3 * q[:, None] + jj.ravel()).ravel())
            vals.append((s * P).ravel())
    av = vertex_areas(X, F, kind="barycentric")
    av = proximity * av / (av.sum() * l2)
    H = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(3 * n, 3 * n))
    H = H + sp.diags(np.repeat(av, 3))
    return H.tocsr(), (av[:, None] * X).ravel()


def thinning_step(X: np.ndarray, F: np.ndarray, seam: np.ndarray | None, radius: float, proximity: float,
                  fidelity: float = 0.0, anchor: Anchor | None = None, Rv: np.ndarray | None = None,
                  cg_iterations: int = 100) -> tuple[np.ndarray, float]:
    """One thinning iteration from ``X`` (the module docstring): returns ``(X', λ̄)`` with λ̄ the mean
    λ of the active stars before the step (the round's progress measure)."""
    n = len(X)
    active = interior_vertex_mask(F, n) & (np.bincount(F.ravel(), minlength=n) >= 4)
    if seam is not None:
        active &= ~seam
    lam, U = star_planes(X, F)
    N = face_normals(X, F)
    T = target_normals(N, F, U, active, radius)
    H, b = normal_fitting_system(X, F, T, proximity)
    if anchor is not None and fidelity > 0:
        _, Hf, gf = pull_gauss_newton(X, F, fidelity, anchor)
        rows = np.repeat(3 * np.arange(n)[:, None] + np.arange(3), 3, axis=1).ravel()
        cols = np.tile(3 * np.arange(n)[:, None] + np.arange(3), (1, 3)).ravel()
        Hb = sp.csr_matrix((Hf.reshape(n, 9).ravel(), (rows, cols)), shape=(3 * n, 3 * n))
        H = H + Hb
        b = b + Hb @ X.ravel() - gf.ravel()
    x, _ = spla.cg(H, b, x0=X.ravel(), rtol=1e-9, maxiter=cg_iterations, M=sp.diags(1.0 / H.diagonal()))
    delta = x.reshape(n, 3) - X
    guard = FoldGuard(F, 180.0, check_folds=True)
    guard.set(X.ravel())
    refs = face_references(F, Rv) if Rv is not None else None
    Xt = damage_free_trial(X, F, delta, 1.0, N, refs, guard)
    return (X if Xt is None else Xt), float(lam[active].mean()) if active.any() else 0.0
