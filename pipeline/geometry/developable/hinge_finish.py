"""The hinge finish of the develop flow: make the vertices off the seams hinges *and* flat at once.

The paper's flow leaves most vertices nearly developable; the snap (:mod:`.snap`) then makes them
flat (K = 0) by least motion, which crumples their stars off the great circle (flat but not
developable, thesis Figure 7.2). This finish instead solves, by Levenberg–Marquardt, the
least-squares problem

    ½ Σ_{v∉S} Σ_{f∋v} w_vf (u_v·N_f)²  +  ½ ρ Σ_{v∉S} K_v²  +  ½ fidelity pull

over the positions: the hinge residuals of every star off the seams S (:mod:`.hinge`, u_v the pole
of the star's best-fit great circle, refreshed every step), its angle defect (7.1) and the
two-sided pull towards the stage input beyond its tolerance (:func:`.fidelity.pull_gauss_newton`).
Each step solves (JᵀWJ + μ diag-scale I) δ = −Jᵀ W r by conjugate gradients (Jacobi
preconditioner; an inexact step is fine, the line search checks it); where the step would damage
a face — turn it by more than ``MAX_TURN_DEG``, invert it against its reference, squeeze it or
fold an edge past 150° — it is withdrawn from that face's vertices, and the step is halved until
the merit drops. It is followed by the flow's small-angle repair (§7.3.1): its flips and collapses let the
triangulation follow the rulings, which a hinge needs (Lemma 7.1: a non-flat hinge has an
antiparallel edge pair along its ruling) and which no motion of the vertices alone provides.

Two additions beyond the star residuals (both optional, both on in the shipped configs):

* *flat seam vertices* (``hinge_flat_seam_cutoff``): seam vertices whose |K| is below the cutoff
  take the ρ K² term too (not the hinge residuals: a point on a crease curve is flat but not a
  hinge), so the curvature left on a seam gathers on its cones instead of spreading thinly along it;
* *released cones* (``hinge_release_iterations``): the finish stops where the fidelity band holds a
  vertex short of flat-and-hinged. Those *stuck* vertices come in small clusters; in each, the one
  worst off (largest λ_v + ρ K_v², :func:`stuck_peaks`) is released as a seam vertex, a new cone that
  takes up the cluster's curvature, and the finish runs again. Concentrated curvature is what a
  piecewise developable surface is made of (§7.1): a cluster of vertices each slightly curved becomes
  one cone with developable stars around it.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from pipeline.geometry.core.quantities import face_normals
from pipeline.geometry.core.topology import unique_edges
from pipeline.geometry.developable.defect import (DefectJacobian, angle_defect_all, corner_angles_jit,
                                                  interior_vertex_mask)
from pipeline.geometry.developable.fidelity import Anchor, pull_gauss_newton
from pipeline.geometry.developable.guard import FoldGuard
from pipeline.geometry.developable.hinge import FLAT_K, HINGE_LAMBDA, star_plane_residuals, star_planes
from pipeline.geometry.developable.kernels import normal_matvec, weighted_column_sums_of_squares
from pipeline.geometry.developable.penalties import face_references
from pipeline.geometry.remeshing.small_angles import repair_carrying_fields

__all__ = ["HingeSettings", "MAX_TURN_DEG", "hinge_merit", "normal_equations", "damaged_faces", "damage_free_trial",
           "flat_seams", "stuck_peaks", "hinge_finish"]

#: no face normal turns by more than this in one step (degrees)
MAX_TURN_DEG = 30.0
#: steps may pass through corners this small (degrees); the repair after the step removes them
TRANSIENT_ANGLE_DEG = 0.5
#: accepted steps between closest-point updates of the fidelity pull (a repair in between carries
#: the closest points over to the new vertices)
REFRESH_STEPS = 4


class HingeSettings(Protocol):
    """What the finish reads (the develop stage's config)."""

    hinge_iterations: int        # Levenberg–Marquardt steps
    hinge_defect_weight: float   # ρ, the weight of Σ K² against the hinge residuals
    hinge_cg_iterations: int     # conjugate-gradient iterations per step
    fidelity: float              # weight of the pull towards the input (0: off)
    min_angle_deg: float         # the small-angle repair's threshold
    hinge_flat_seam_cutoff: float  # seam vertices with |K| below this are pulled flat too (0: off)
    hinge_release_iterations: int  # steps after releasing the stuck peaks as cones (0: no release)


def _active(F: np.ndarray, n: int, seam: np.ndarray) -> np.ndarray:
    """Interior vertices off the seams with at least four faces (valence-3 vertices cannot be
    non-flat hinges, Lemma 7.3)."""
    return interior_vertex_mask(F, n) & ~seam & (np.bincount(F.ravel(), minlength=n) >= 4)


def hinge_merit(X: np.ndarray, F: np.ndarray, active: np.ndarray, rho: float, fidelity: float,
                anchor: Anchor | None, flat: np.ndarray | None = None) -> float:
    """The finish's objective at ``X``: ½ Σ_active λ_v + ½ ρ Σ_{active ∪ flat} K² (+ the halved pull),
    where λ_v = min_u Σ_f w (u·N_f)² (:func:`~.hinge.star_planes`): the residuals' sum of squares at
    the best-fit great circles of ``X``; ``flat`` (n,) bool: seam vertices pulled flat, not hinged
    (:func:`flat_seams`), or None."""
    return _merit_and_planes(X, F, active, rho, fidelity, anchor, flat)[0]


def _defect_rows(active: np.ndarray, flat: np.ndarray | None) -> np.ndarray:
    """The vertices whose angle defect the finish pulls to 0: the active ones and the flat seams."""
    return active if flat is None else active | flat


def _merit_and_planes(X, F, active, rho, fidelity, anchor, flat=None):
    """``(e, (λ, u))``: :func:`hinge_merit` at ``X`` and the star planes it measured
    (:func:`~.hinge.star_planes`), which the next step's residuals reuse when ``X`` is accepted."""
    lam, u = star_planes(X, F)
    K = angle_defect_all(X, F, corner_angles_jit(X, F))
    rows = _defect_rows(active, flat)
    e = 0.5 * float(lam[active].sum()) + 0.5 * rho * float(K[rows] @ K[rows])
    if anchor is not None and fidelity > 0:
        e += pull_gauss_newton(X, F, fidelity, anchor)[0]
    return e, (lam, u)


def _column_sums_of_squares(J: sp.csr_matrix, w: np.ndarray | None = None) -> np.ndarray:
    """``(cols,)``: Σ_r w_r J_rc², the diagonal of JᵀWJ (W = diag(w), or the identity), in one
    compiled pass (:func:`~.kernels.weighted_column_sums_of_squares`)."""
    return weighted_column_sums_of_squares(J.data, J.indices, J.indptr,
                                           np.empty(0) if w is None else np.ascontiguousarray(w, dtype=np.float64),
                                           J.shape[1])


def normal_equations(X, F, active, rho, fidelity, anchor, defect: DefectJacobian, planes=None, flat=None):
    """The Gauss–Newton model of the finish's objective at ``X``: ``(apply, diagonal, g)`` with
    ``apply(x, μ=0)`` = (H + μ I) x for H = JᵀWJ + ρ J_KᵀJ_K + the pull's 3×3 blocks (J, W: the
    star-plane residuals' Jacobian and weights, rows of ``active``; J_K: the angle defects'
    Jacobian, rows of ``active`` and of the flat seams ``flat``), ``diagonal (3n,)`` = diag(H) and
    ``g (3n,)`` = Jᵀ W r + ρ J_Kᵀ K (+ the pull's gradient). ``planes``: the star planes at ``X``,
    when known (:func:`~.hinge.star_plane_residuals`).

    H is applied without being formed (forming it cost as much as the whole conjugate-gradient
    solve), by one compiled pass over the rows of J and J_K (:func:`~.kernels.normal_matvec`, the
    same bits as the four scipy products it replaces, in under half their time)."""
    res = star_plane_residuals(X, F, active, planes)
    K, JK = defect(X)
    rows = np.flatnonzero(_defect_rows(active, flat))
    Jk = JK[rows]
    J, w = res.J, res.w
    diagonal = _column_sums_of_squares(J, w) + rho * _column_sums_of_squares(Jk)
    g = J.T @ (w * res.r) + rho * (Jk.T @ K[rows])
    Hf = np.zeros((0, 3, 3))
    if anchor is not None and fidelity > 0:
        _, Hf, gf = pull_gauss_newton(X, F, fidelity, anchor)
        diagonal = diagonal + np.einsum("nii->ni", Hf).ravel()
        g = g + gf.ravel()
    # J's rows: nine entries, three vertices' coordinates (star_plane_residuals builds them so)
    blocks = np.ascontiguousarray(J.data.reshape(-1, 9))
    cols = np.ascontiguousarray(J.indices.reshape(-1, 9)[:, ::3], dtype=np.uint64)
    Kd, Ki, Kp = Jk.data, Jk.indices.astype(np.uint64), Jk.indptr.astype(np.uint64)
    Hf, w = np.ascontiguousarray(Hf, dtype=np.float64), np.ascontiguousarray(w, dtype=np.float64)

    def apply(x, damping=0.0):
        return normal_matvec(blocks, cols, w, Kd, Ki, Kp, float(rho), Hf, float(damping),
                             np.ascontiguousarray(x, dtype=np.float64))

    return apply, diagonal, g


def _step(X, F, active, rho, settings, anchor, mu, defect: DefectJacobian, planes=None, flat=None):
    """The Levenberg–Marquardt step δ (n,3) at X: (H + μ mean(diag H) I) δ = −g
    (:func:`normal_equations`) by conjugate gradients, Jacobi-preconditioned, at most
    ``hinge_cg_iterations`` iterations; ``defect``: the angle defects' Jacobian on this
    connectivity; ``planes``: the star planes at X, when known; ``flat``: the flat seams."""
    n = len(X)
    apply, diagonal, g = normal_equations(X, F, active, rho, settings.fidelity, anchor, defect, planes, flat)
    damping = mu * float(diagonal.mean())
    diagonal = diagonal + damping
    M = spla.LinearOperator((3 * n, 3 * n), matvec=lambda x: apply(x, damping), dtype=np.float64)
    P = spla.LinearOperator((3 * n, 3 * n), matvec=lambda x: x / diagonal, dtype=np.float64)
    delta, _ = spla.cg(M, -g, rtol=1e-9, maxiter=settings.hinge_cg_iterations, M=P)
    return delta.reshape(n, 3)


def damaged_faces(Xt, F, N0, references, guard: FoldGuard) -> np.ndarray:
    """``(m,) bool``: faces the trial ``Xt`` would damage — turned by more than MAX_TURN_DEG,
    inverted against their reference, squeezed below TRANSIENT_ANGLE_DEG, or on an edge newly
    folded past 150°."""
    Nt = face_normals(Xt, F)
    bad = np.einsum("ij,ij->i", Nt, N0) < np.cos(np.radians(MAX_TURN_DEG))
    if references is not None:
        bad |= (np.einsum("ij,ij->i", N0, references) >= 0) & (np.einsum("ij,ij->i", Nt, references) < 0)
    bad |= corner_angles_jit(Xt, F).min(axis=1) <= np.radians(TRANSIENT_ANGLE_DEG)
    bad[guard.ef[guard.new_folds(Nt)].ravel()] = True
    return bad


def damage_free_trial(X, F, delta, t, N0, references, guard):
    """``X + t δ`` with δ zeroed on the vertices of faces the step would damage (and their
    neighbours), at most three times; None when damage remains. Damage is local (an ear, a tip):
    the rest of the mesh still takes the step."""
    delta = delta.copy()
    for _ in range(4):
        Xt = X + t * delta
        bad = damaged_faces(Xt, F, N0, references, guard)
        if not bad.any():
            return Xt
        hit = np.zeros(len(X), dtype=bool)
        hit[F[bad].ravel()] = True
        hit[F[hit[F].any(axis=1)].ravel()] = True
        delta[hit] = 0.0
    return None


def flat_seams(X: np.ndarray, F: np.ndarray, seam: np.ndarray, cutoff: float) -> np.ndarray | None:
    """``(n,) bool``: the interior seam vertices with |K| < ``cutoff``, which the finish pulls flat
    (K = 0, not hinged: points of a crease curve); None when ``cutoff`` is 0."""
    if cutoff <= 0:
        return None
    n = len(X)
    K = angle_defect_all(X, F, corner_angles_jit(X, F))
    return seam & interior_vertex_mask(F, n) & (np.abs(K) < cutoff)


def stuck_peaks(X: np.ndarray, F: np.ndarray, active: np.ndarray, rho: float) -> np.ndarray:
    """``(n,) bool``: the stuck vertices worst off among their stuck neighbours. A vertex is stuck
    when it is active but not flat and hinged (|K| ≥ FLAT_K or λ ≥ HINGE_LAMBDA, the hinge-DAF's
    tests, :mod:`.hinge`); its score is its share of the merit, λ_v + ρ K_v², and a peak's score is
    larger than that of every stuck vertex it shares an edge with, equal scores ordered by vertex
    index (so every cluster of stuck vertices has at least one peak, and no two peaks are
    neighbours)."""
    n = len(X)
    lam, _ = star_planes(X, F)
    K = angle_defect_all(X, F, corner_angles_jit(X, F))
    stuck = active & ~((np.abs(K) < FLAT_K) & (lam < HINGE_LAMBDA))
    rank = np.empty(n, dtype=np.int64)   # distinct: the score's order, ties by index
    rank[np.lexsort((np.arange(n), lam + rho * K ** 2))] = np.arange(n)
    rank[~stuck] = -1
    E = unique_edges(F)[0]
    beside = np.full(n, -1, dtype=np.int64)
    np.maximum.at(beside, E[:, 0], rank[E[:, 1]])
    np.maximum.at(beside, E[:, 1], rank[E[:, 0]])
    return stuck & (rank > beside)


def hinge_finish(X: np.ndarray, F: np.ndarray, seam: np.ndarray, settings: HingeSettings,
                 anchor: Anchor | None = None, Rv: np.ndarray | None = None, progress=None):
    """Run the finish from ``(X (n,3), F (m,3))`` with the seam vertices ``seam (n,) bool`` left free
    (those with |K| < ``hinge_flat_seam_cutoff`` pulled flat, :func:`flat_seams`):
    ``hinge_iterations`` steps; then, when ``hinge_release_iterations`` > 0, the stuck peaks
    (:func:`stuck_peaks`) join the seams and that many more steps follow.

    ``anchor``: the flow's fidelity correspondences (refreshed here); ``Rv (n,3)``: the orientation
    references carried by the flow (no face may invert against them), carried through the repairs
    like the seam mask; ``progress``: a bar advanced once per step. Returns ``(X, F, seam, Rv,
    stats)`` with stats ``hinge_steps`` (accepted), ``hinge_rejected``, ``hinge_released`` (cones
    released) and ``hinge_merit_start/end`` (at the first and the last step)."""
    stats = {"hinge_steps": 0, "hinge_rejected": 0, "hinge_released": 0}
    phases = [settings.hinge_iterations]
    if settings.hinge_release_iterations > 0:
        phases.append(settings.hinge_release_iterations)
    for phase, steps in enumerate(phases):
        if phase > 0:
            released = stuck_peaks(X, F, _active(F, len(X), seam), settings.hinge_defect_weight)
            seam = seam | released
            stats["hinge_released"] += int(released.sum())
        X, F, seam, Rv, run = _lm_steps(X, F, seam, settings, steps, anchor, Rv, progress)
        stats["hinge_steps"] += run["accepted"]
        stats["hinge_rejected"] += run["rejected"]
        stats.setdefault("hinge_merit_start", run["merit_start"])
    active = _active(F, len(X), seam)
    stats["hinge_merit_end"] = hinge_merit(X, F, active, settings.hinge_defect_weight, settings.fidelity, anchor,
                                           flat_seams(X, F, seam, settings.hinge_flat_seam_cutoff))
    return X, F, seam, Rv, stats


def _lm_steps(X, F, seam, settings: HingeSettings, steps: int, anchor, Rv, progress):
    """``steps`` Levenberg–Marquardt steps of the finish (:func:`hinge_finish`), the damping starting
    afresh; returns ``(X, F, seam, Rv, {accepted, rejected, merit_start})``."""
    rho = settings.hinge_defect_weight
    mu, accepted, rejected = 0.1, 0, 0
    if anchor is not None:
        anchor.refresh(X)
    merit_start, e_next, defect, changed, planes, flat_before = None, None, None, False, None, None
    for _ in range(steps):
        n = len(X)
        active = _active(F, n, seam)
        flat = flat_seams(X, F, seam, settings.hinge_flat_seam_cutoff)
        # the accepted trial's merit (and star planes) is this step's start unless the repair, a
        # refresh or a change of the flat seams changed it
        if flat is not None and (flat_before is None or not np.array_equal(flat, flat_before)):
            e_next = None
        flat_before = flat
        if e_next is None:
            e0, planes = _merit_and_planes(X, F, active, rho, settings.fidelity, anchor, flat)
        else:
            e0 = e_next
        merit_start = e0 if merit_start is None else merit_start
        if defect is None or changed:   # connectivity tables, rebuilt when a repair changed F
            defect, guard = DefectJacobian(F, n), FoldGuard(F, 180.0, check_folds=True)
        delta = _step(X, F, active, rho, settings, anchor, mu, defect, planes, flat)
        N0 = face_normals(X, F)
        refs = face_references(F, Rv) if Rv is not None else None
        guard.set(X.ravel())
        t, ok = 1.0, False
        e_next = None
        while t > 1e-3:
            Xt = damage_free_trial(X, F, delta, t, N0, refs, guard)
            e_trial, planes_trial = (_merit_and_planes(Xt, F, active, rho, settings.fidelity, anchor, flat)
                                     if Xt is not None else (np.inf, None))
            if e_trial < e0:
                ok = True
                break
            t *= 0.5
        if progress is not None:
            progress.update()
            progress.set_postfix(finish="hinge", merit=f"{e0:.3g}", faces=len(F))
        if not ok:
            rejected += 1
            mu *= 4.0
            e_next, changed = e0, False   # X and F (and so the planes) are unchanged
            continue
        accepted += 1
        mu = max(mu / 2.0, 1e-2) if t == 1.0 else mu
        P = anchor.P if anchor is not None else None
        X, F, changed, (seam, Rv, P) = repair_carrying_fields(Xt, F, settings.min_angle_deg, seam, Rv, P)
        refreshed = anchor is not None and accepted % REFRESH_STEPS == 0
        if refreshed:
            anchor.refresh(X)
        elif anchor is not None and changed:   # closest points carried, refreshed on schedule
            anchor.renumber(X, P)
        e_next = None if changed or refreshed else e_trial
        planes = None if changed else planes_trial   # the planes do not depend on the anchor
    return X, F, seam, Rv, {"accepted": accepted, "rejected": rejected, "merit_start": float(merit_start or 0.0)}
