"""Snap nearly developable vertices onto K = 0 with least motion (Gauss–Newton), the last step of
the develop finish: the vertices that are nearly flat become exactly flat (K = 0, (7.1)), the seam
and cone vertices take up the curvature Gauss–Bonnet requires, and no face is damaged on the way.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from pipeline.geometry.core.quantities import face_normals, row_norms
from pipeline.geometry.developable.defect import DefectJacobian, angle_defect_all, corner_angles_jit, interior_vertex_mask
from pipeline.geometry.developable.guard import FoldGuard

__all__ = ["snap_flat", "solve_spd"]


def solve_spd(A: sp.spmatrix, b: np.ndarray) -> np.ndarray:
    """``A⁻¹ b`` for a sparse symmetric positive definite ``A (k,k)``: SuperLU in symmetric mode
    (diagonal pivots, the minimum-degree ordering of ``Aᵀ + A``), which keeps the fill of the
    mesh-shaped normal matrices ``J Jᵀ`` about a quarter lower than the default (column-AMD with
    partial pivoting, ``spsolve``) and factors ~2.5× faster at 24k faces (docs/decisions.md,
    Develop). Raises ``RuntimeError`` when the factor is exactly singular."""
    lu = spla.splu(sp.csc_matrix(A), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                   options={"SymmetricMode": True})
    return lu.solve(b)


def snap_flat(X: np.ndarray, F: np.ndarray, cutoff: float, iterations: int, min_angle_deg: float,
              max_turn_deg: float = 10.0, max_total_turn_deg: float = 45.0, references: np.ndarray | None = None,
              max_move: float = np.inf, free: np.ndarray | None = None):
    """Project the nearly developable vertices of ``(X (n,3), F (m,3))`` onto K = 0 (7.1) with least
    motion (Gauss–Newton). Returns ``(X', stats)``.

    The interior vertices with |K| < ``cutoff`` at the start are the constraints K_v(x) = 0; seam
    and cone vertices stay free to take up the curvature (Gauss–Bonnet), and so do the vertices in
    ``free (n,) bool`` (the seams), whatever their |K|. Each of at most ``iterations`` iterations
    takes the minimum-norm linearised correction δ = −Jᵀ (J Jᵀ + μI)⁻¹ K (J = ∂K/∂x of the
    constrained rows, :class:`~pipeline.geometry.developable.defect.DefectJacobian`, μ = 1e-10 ·
    mean diag J Jᵀ), halved until Σ K² over the constrained rows decreases and the step damages no
    face: no corner below ``min_angle_deg``, no face normal turned by more than ``max_turn_deg`` in
    the iteration nor by more than ``max_total_turn_deg`` since the snap began, no face inverted
    against ``references (m,3)`` (where it was upright), no new fold-over (an edge turning by more
    than 150°) and no vertex further than ``max_move`` from where it started. Constraints that
    cannot be met without such damage are released, with the one-ring of the faces concerned.

    ``stats``: ``snap_constraints`` (vertices constrained at the start), ``snap_iterations``
    (accepted steps), ``snap_dropped`` (constraints released) and ``snap_max_abs_K`` (largest |K|
    left on a kept constraint); the last two only when there was a constraint. The caller repairs
    small angles afterwards.
    """
    n = len(X)
    defect_jacobian = DefectJacobian(F, n)
    K, J = defect_jacobian(X)
    cand = interior_vertex_mask(F, n) & (np.abs(K) < cutoff)
    if free is not None:
        cand &= ~free
    rows = np.flatnonzero(cand)
    stats = {"snap_constraints": int(len(rows)), "snap_iterations": 0}
    if len(rows) == 0:
        return X, stats
    thr = np.radians(min_angle_deg)
    cos_turn = np.cos(np.radians(max_turn_deg))
    err = float(K[rows] @ K[rows])
    N_start = face_normals(X, F)
    X_start = X.copy()
    cos_total = np.cos(np.radians(max_total_turn_deg))
    guard = FoldGuard(F, 180.0, check_folds=True)  # its fold bookkeeping only: no new fold-overs
    guard.set(X.ravel())
    upright = None if references is None else (N_start * references).sum(axis=1) >= 0
    stats["snap_dropped"] = 0

    def damage_tests(Xt, Nt, N0, angles=None):
        """The face damage tests of a trial Xt (normals Nt, corner angles ``angles`` when already
        computed; Nt None: computed after the first test, which most rejected trials fail), lazily,
        one ``(m,) bool`` per test: too thin, turned too far since the iteration began (normals N0)
        or since the snap began, inverted, on a new fold, too far moved."""
        yield (corner_angles_jit(Xt, F) if angles is None else angles).min(axis=1) < thr
        Nt = face_normals(Xt, F) if Nt is None else Nt
        yield (Nt * N0).sum(axis=1) < cos_turn
        yield (Nt * N_start).sum(axis=1) < cos_total
        if upright is not None:
            yield upright & ((Nt * references).sum(axis=1) < 0)
        folded = np.zeros(len(F), dtype=bool)
        folded[guard.ef[guard.new_folds(Nt)].ravel()] = True
        yield folded
        if np.isfinite(max_move):
            yield (row_norms(Xt - X_start) > max_move)[F].any(axis=1)

    def bad_faces(Xt, Nt, N0, angles=None):
        """``(m,) bool``: the faces the trial would damage (any test of :func:`damage_tests`)."""
        bad = np.zeros(len(F), dtype=bool)
        for test in damage_tests(Xt, Nt, N0, angles):
            bad |= test
        return bad

    def damages(Xt, Nt, N0, angles):
        """Whether the trial damages some face: :func:`bad_faces` ``.any()``, stopping at the
        first test that fails (most rejected trials fail the first or second)."""
        return any(test.any() for test in damage_tests(Xt, Nt, N0, angles))

    for _ in range(iterations):
        Jr = J[rows]
        A = (Jr @ Jr.T).tocsc()
        mu = 1e-10 * float(A.diagonal().mean())
        if err < 1e-18:
            break  # already on K = 0 (e.g. a flat sheet): nothing to snap
        try:
            y = solve_spd(A + mu * sp.identity(len(rows), format="csc"), K[rows])
        except RuntimeError:  # singular system (an exactly singular factor): stop snapping
            break
        if not np.all(np.isfinite(y)):
            break
        delta = -(Jr.T @ y).reshape(n, 3)
        N0 = face_normals(X, F)
        t = 1.0
        accepted = False
        for _ in range(12):
            Xt = X + t * delta
            angles = corner_angles_jit(Xt, F)  # shared by K and the thin-face test
            Kt = angle_defect_all(Xt, F, angles)  # the Jacobian only for the accepted step
            et = float(Kt[rows] @ Kt[rows])
            if et < err and not damages(Xt, None, N0, angles):
                accepted = True
                Kt, Jt = defect_jacobian(Xt)
                break
            t *= 0.5
        if not accepted:
            # a few constraints can only be met by damaging faces (thin tips, near-folds): release
            # the vertices of the faces the half step would damage and try again
            hit = np.zeros(n, dtype=bool)
            for t in (2.0 ** -11, 0.5):  # the faces even a tiny step damages; else the half step's
                Xt = X + t * delta
                hit[F[bad_faces(Xt, face_normals(Xt, F), N0)].ravel()] = True
                if hit.any():
                    break
            hit[F[hit[F].any(axis=1)].ravel()] = True  # and their one-ring: it moves them
            keep = ~hit[rows]
            if keep.all():
                break
            stats["snap_dropped"] += int((~keep).sum())
            rows = rows[keep]
            if not len(rows):
                break  # every constraint released: nothing left to snap
            err = float(K[rows] @ K[rows])
            continue
        X, K, J, err = Xt, Kt, Jt, et
        stats["snap_iterations"] += 1
        if err < 1e-18:
            break
    stats["snap_max_abs_K"] = float(np.abs(K[rows]).max(initial=0.0))
    return X, stats
