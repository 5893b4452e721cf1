"""The developable flow."""

from __future__ import annotations

import numpy as np

from pipeline.geometry.developable.fidelity import Anchor
from pipeline.geometry.developable.guard import FoldGuard
from pipeline.geometry.developable.penalties import defect_penalty, face_references, orientation_penalty
from pipeline.geometry.developable.seams import finish_seam_mask
from pipeline.geometry.developable.snap import snap_flat


def objective(name: str, F: np.ndarray, n: int, fidelity: float, target, guard: FoldGuard | None = None,
               orientation=None, defect=None, energy_weight: float = 1.0, defect_mask=None):
    """x (3n,) -> (E, ∇E): energy_weight · the developability energy, plus the optional penalties
    (orientation, defect) and fidelity·Σ_v A_v (|x_v − p_v| − δ)₊² / ΣA, where p_v is the closest
    point of the stage input to x_v (``target.P``, refreshed by the caller every few steps: a
    closest-point query costs about three energy evaluations) and δ = ``target.tolerance``, plus the
    same for every input vertex against its nearest flowed vertex (weights: input vertex areas).

    With a ``guard`` (set to the current iterate by the caller), trial points it rejects get
    E = +∞ (and a zero gradient), which the line searches treat as "step too long"."""
    from pipeline.geometry.developable.energies import energy, star_topology
    from pipeline.geometry.core.quantities import vertex_areas

    topo = star_topology(F, n)
    if defect is not None:
        from pipeline.geometry.core.topology import boundary_vertex_mask

        interior = ~boundary_vertex_mask(F, n) & (np.bincount(F.ravel(), minlength=n) > 0)
        if defect_mask is not None:
            interior &= defect_mask

    def fun(x):
        if guard is not None and guard.N is not None and not guard.ok(x):
            return np.inf, np.zeros_like(x)
        X = x.reshape(n, 3)
        if energy_weight > 0:
            E, G = energy(name, X, F, topo)
            f, G = energy_weight * float(E.sum()), energy_weight * G
        else:
            f, G = 0.0, np.zeros_like(X)
        if orientation is not None:
            R, cos_limit, weight = orientation
            Eo, Go = orientation_penalty(X, F, R, cos_limit, weight)
            f += Eo
            G = G + Go
        if defect is not None:
            Ed, Gd = defect_penalty(X, F, interior, *defect)
            f += Ed
            G = G + Gd
        if fidelity > 0:
            A = vertex_areas(X, F, kind="barycentric")
            w = fidelity * A / A.sum()
            D = X - target.P
            d = np.linalg.norm(D, axis=1)
            excess = np.maximum(d - target.tolerance, 0.0)
            f += float(w @ (excess ** 2))
            # ∇ (d − δ)₊² = 2 (d − δ)₊ (x − p)/d, with p and the area weights held fixed
            G = G + (2.0 * w * excess / np.maximum(d, 1e-300))[:, None] * D
            # reverse pull: input vertex p_i -> its nearest flowed vertex x_r(i)
            D2 = X[target.reverse] - target.V0
            d2 = np.linalg.norm(D2, axis=1)
            ex2 = np.maximum(d2 - target.tolerance, 0.0)
            w2 = fidelity * target.w0
            f += float(w2 @ (ex2 ** 2))
            g2 = (2.0 * w2 * ex2 / np.maximum(d2, 1e-300))[:, None] * D2
            for j in range(3):
                G[:, j] += np.bincount(target.reverse, weights=g2[:, j], minlength=n)
        return f, G.ravel()

    return fun


def converged(descents: list[float], f: float, rule, gnorm: float, n: int) -> bool:
    """Stop when |g|/√n < tol, or the optimiser's own descent over the last ``window`` steps is below
    ``relative_decrease`` · E. Only the decrease achieved by the steps counts: remeshing changes
    the energy too (up or down) and would otherwise stop the round early or keep it running."""
    if gnorm / np.sqrt(n) < rule.gradient_tolerance:
        return True
    if len(descents) >= rule.window:
        return f <= 0 or sum(descents[-rule.window:]) < rule.relative_decrease * f
    return False


def flow(V: np.ndarray, F: np.ndarray, config, progress=None):
    """Run the schedule on (V, F) (already unit-scaled).

    Returns (V, F, history rows (round, iteration, energy, |g|/√n, faces), info dict with steps,
    evaluations, repairs and per-round stop reasons)."""
    from scipy.spatial import cKDTree

    from pipeline.geometry.core.distance import MeshDistance
    from pipeline.geometry.remeshing.small_angles import repair_small_angles
    from pipeline.geometry.developable.optimize import make_optimizer
    from pipeline.geometry.core.quantities import vertex_normals
    from pipeline.geometry.core.subdivision import midpoint_subdivide

    target = Anchor(MeshDistance(V, F), config.fidelity_tolerance, V, F) if config.fidelity > 0 else None
    # reference normals for the orientation penalty: the input's vertex normals, carried along by
    # subdivision (interpolated) and repair (a vertex inherits its nearest old vertex's)
    Rv = vertex_normals(V, F)
    cos_limit = float(np.cos(np.radians(config.orientation_limit_deg)))

    def round_objective(rnd, V, F, guard):
        orientation = None
        if config.orientation_weight > 0:
            orientation = (face_references(F, Rv), cos_limit, config.orientation_weight)
        defect = (rnd.defect_cutoff, rnd.defect_weight, rnd.defect_smoothing) if rnd.defect_weight > 0 else None
        return objective(rnd.energy, F, len(V), config.fidelity, target, guard, orientation, defect,
                          rnd.energy_weight, None if seam is None else ~seam)

    def seams(name, V, F, threshold, defect):
        return finish_seam_mask(V, F, name, threshold, defect, config.seam_min_size)

    rounds = list(config.rounds)
    history: list[tuple] = []
    info = {"steps": 0, "evaluations": 0, "repairs": 0, "stop": []}
    r = 0
    seam = None
    while r < len(rounds):
        rnd = rounds[r]
        if rnd.subdivide_before:
            V, F, fields = midpoint_subdivide(V, F, {"R": Rv})
            Rv = fields["R"] / np.maximum(np.linalg.norm(fields["R"], axis=1, keepdims=True), 1e-300)
        seam = None
        if rnd.defect_weight > 0 and rnd.seam_energy > 0:
            seam = seams(rnd.energy, V, F, rnd.seam_energy, rnd.seam_defect)
        if seam is not None:
            info["seam_vertices"] = int(seam.sum())
        opts = {"step": rnd.step} if rnd.optimizer == "fixed" else {}
        opt = make_optimizer(rnd.optimizer, **opts)
        guard = FoldGuard(F, config.max_face_turn_deg)
        fun = round_objective(rnd, V, F, guard)
        x = V.ravel().copy()
        guard.set(x)
        if target is not None:
            target.refresh(V)
        f, g = fun(x)
        descents: list[float] = []
        reason = "max_iterations"
        for it in range(rnd.max_iterations):
            res = opt(fun, x, f, g)
            info["steps"] += 1
            info["evaluations"] += res.evaluations
            if not res.ok:
                reason = "no_descent"  # no acceptable step along −g either
                break
            descents.append(f - res.f)
            x, f, g = res.x, res.f, res.g
            V = x.reshape(-1, 3)
            V2, F2, changed = repair_small_angles(V, F, config.min_angle_deg)
            if changed:
                near = cKDTree(V).query(V2)[1]
                Rv = Rv[near]
                if seam is not None:
                    seam = seam[near]
                V, F = V2, F2
                info["repairs"] += 1
                opt.reset(keep_scale=True)  # the variables were renumbered
                guard = FoldGuard(F, config.max_face_turn_deg)
                fun = round_objective(rnd, V, F, guard)
                x = V.ravel().copy()
                guard.set(x)
                if target is not None:
                    target.refresh(V)
                f, g = fun(x)
            else:
                guard.set(x)
                if target is not None and (it + 1) % config.fidelity_refresh == 0:
                    target.refresh(V)  # the objective moved: the next step starts afresh
                    opt.reset(keep_scale=True)
                    f, g = fun(x)
            gnorm = float(np.linalg.norm(g))
            history.append((r, it, f, gnorm / np.sqrt(len(V)), len(F)))
            if progress is not None:
                progress.update()
                progress.set_postfix(round=r, energy=f"{f:.4g}", grad=f"{gnorm / np.sqrt(len(V)):.2e}", faces=len(F))
            if converged(descents, f, rnd.stop, gnorm, len(V)):
                reason = "converged"
                break
        V = x.reshape(-1, 3)
        info["stop"].append(reason)
        if rnd.defect_weight == 0 and rnd.energy_weight > 0:
            # the paper's flow alone: measured before any polishing round or snap changes it
            info["flow"] = (V.copy(), F.copy())
        if config.auto_subdivide and reason != "max_iterations" and 4 * len(F) <= config.max_faces \
                and r == len(rounds) - 1:
            rounds.append(rnd.model_copy(update={"subdivide_before": True}))
        r += 1
    V2, F2, changed = repair_small_angles(V, F, config.min_angle_deg)
    if changed:
        Rv = Rv[cKDTree(V).query(V2)[1]]
        V, F = V2, F2
    info["polished"] = (V.copy(), F.copy())
    if config.snap_cutoff > 0 and config.snap_iterations > 0:
        free = None
        if config.snap_seam_energy > 0:
            free = seams(config.rounds[-1].energy, V, F, config.snap_seam_energy, config.snap_seam_defect)
            info["snap_seam_vertices"] = int(free.sum())
        passes = 0
        # the old finish snapped with half the angle floor and repaired in between; with fixed seams
        # the full floor is kept (on bunny the repairs between passes folded 3 edges over, 173°)
        floor = config.min_angle_deg if free is not None else 0.5 * config.min_angle_deg
        for _ in range(3):  # snap, repair (if needed), snap the repaired mesh again
            V, snap_stats = snap_flat(V, F, config.snap_cutoff, config.snap_iterations, floor,
                                      references=face_references(F, Rv), max_move=config.snap_max_move,
                                      free=free)
            for key in ("snap_iterations", "snap_dropped"):  # totals over the passes
                snap_stats[key] = snap_stats.get(key, 0) + info.get(key, 0)
            info.update(snap_stats)
            passes += 1
            V2, F2, changed = repair_small_angles(V, F, config.min_angle_deg)
            # with fixed seams, a pass that stopped short of K = 0 (iteration cap) gets another go
            unfinished = free is not None and snap_stats.get("snap_max_abs_K", 0.0) > 1e-9 \
                and snap_stats["snap_iterations"] > info.get("_snap_iterations_before", 0)
            info["_snap_iterations_before"] = snap_stats["snap_iterations"]
            if not changed and not unfinished:
                break
            if not changed:
                continue
            near = cKDTree(V).query(V2)[1]
            Rv = Rv[near]
            if free is not None:
                free = free[near]
            V, F = V2, F2
        info["snap_passes"] = passes
        info.pop("_snap_iterations_before", None)
    info["face_references"] = face_references(F, Rv)
    return V, F, np.asarray(history, dtype=np.float64).reshape(-1, 5), info
