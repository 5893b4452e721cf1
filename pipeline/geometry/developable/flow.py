"""The develop flow (thesis §7.3): a schedule of rounds, each minimising one developability energy
(§7.2, appendix C) plus optional penalties with one optimiser (§7.3.1) until a stopping rule holds,
optionally after a 4-1 midpoint subdivision (§7.3.2); small triangles are repaired after every step
(§7.3.1, Figure 7.14). After the rounds, the optional seam-aware finish snaps the nearly flat
vertices onto K = 0 (:func:`~pipeline.geometry.developable.snap.snap_flat`).

The settings are read by attribute (the develop stage passes its pydantic ``Config``); the
protocols :class:`StopSettings`, :class:`RoundSettings` and :class:`FlowSettings` list every
attribute read, the stage's config documents their meaning and defaults.
"""

from __future__ import annotations

from typing import Protocol, Sequence

import numpy as np
from scipy.spatial import cKDTree
from threadpoolctl import threadpool_limits

from pipeline.geometry.core.distance import MeshDistance
from pipeline.geometry.core.quantities import corner_edge_lengths, face_normals, vertex_normals
from pipeline.geometry.core.subdivision import midpoint_subdivide
from pipeline.geometry.developable.defect import interior_vertex_mask
from pipeline.geometry.developable.energies import energy, star_topology
from pipeline.geometry.developable.fidelity import Anchor, input_pull, surface_pull
from pipeline.geometry.developable.guard import FoldGuard
from pipeline.geometry.developable.hinge import hinge_daf
from pipeline.geometry.developable.hinge_finish import hinge_finish
from pipeline.geometry.developable.ruling_flips import ruling_aligned_flips
from pipeline.geometry.developable.optimize import make_optimizer
from pipeline.geometry.developable.penalties import defect_penalty, face_references, orientation_penalty
from pipeline.geometry.developable.seams import finish_seam_mask
from pipeline.geometry.developable.snap import snap_flat
from pipeline.geometry.developable.thinning import thinning_step
from pipeline.geometry.remeshing.small_angles import repair_carrying_fields

__all__ = ["StopSettings", "RoundSettings", "FlowSettings", "objective", "converged", "flow"]


class StopSettings(Protocol):
    """When a round stops (:func:`converged`)."""

    window: int                 # steps over which the optimiser's descent is summed
    relative_decrease: float    # stop when that descent < relative_decrease · E
    gradient_tolerance: float   # stop when |g| / √n < this


class RoundSettings(Protocol):
    """One round of the schedule."""

    method: str                 # "flow" (minimise the energy) or "thinning" (Gauss image thinning)
    thinning_radius_deg: float  # thinning: a face's normal is projected onto circles this close
    thinning_proximity: float   # thinning: weight of the step's least-motion term
    energy: str                 # developability energy, a key of energies.ENERGIES
    optimizer: str              # "fixed", "backtracking" or "lbfgs" (optimize.make_optimizer)
    max_iterations: int
    step: float                 # the fixed optimiser's step
    subdivide_before: bool      # 4-1 subdivide before the round
    energy_weight: float        # weight of the energy (0: a polishing round)
    defect_weight: float        # weight of the defect penalty (0: off)
    defect_cutoff: float        # τ of the defect penalty
    defect_smoothing: float     # δ of the defect penalty (0: K²)
    seam_energy: float          # with a defect_weight: seam vertices exempt from it (0: none)
    seam_defect: float          # |K| that makes a seam vertex too (0: off)
    stop: StopSettings


class FlowSettings(Protocol):
    """The whole schedule and its finish."""

    rounds: Sequence[RoundSettings]
    auto_subdivide: bool        # after a converged last round, subdivide and run it again ...
    max_faces: int              # ... while the mesh stays under this many faces
    min_angle_deg: float        # small-angle repair threshold
    fidelity: float             # weight of the pull towards the input (0: off)
    fidelity_tolerance: float   # distance the pull leaves free
    fidelity_keep_developable: bool  # ... except in the input's developable regions (tolerance 0)
    fidelity_refresh: int       # steps between closest-point updates
    orientation_weight: float   # weight of the orientation penalty (0: off)
    orientation_limit_deg: float  # its free cone
    max_face_turn_deg: float    # largest face turn per step (the fold guard)
    seam_min_size: int          # seam groups smaller than this are dropped
    seam_thinning: bool         # seam sets thinned to curves one vertex wide
    snap_cutoff: float          # snap vertices with |K| below this (0: no snap)
    snap_iterations: int        # Gauss–Newton iterations per snap pass
    snap_seam_energy: float     # vertices with the last round's energy ≥ this are never snapped (0: off)
    snap_seam_defect: float     # |K| that makes such a seam vertex too (0: off)
    snap_max_move: float        # no vertex moves further in a snap pass
    finish: str                 # "snap" (K = 0 by least motion), "hinge" (hinge_finish) or "none"
    hinge_iterations: int       # the hinge finish's Levenberg–Marquardt steps
    hinge_defect_weight: float  # its ρ: weight of Σ K² against the hinge residuals
    hinge_cg_iterations: int    # conjugate-gradient iterations per step
    hinge_ruling_flips: bool    # flip edges towards the ruling field before the hinge finish
    hinge_flat_seam_cutoff: float  # seam vertices with |K| below this are pulled flat by the finish
    hinge_release_iterations: int  # finish steps after releasing its stuck peaks as cones (0: none)


def objective(F: np.ndarray, n: int, energy_name: str, energy_weight: float = 1.0, *, orientation=None,
              defect=None, fidelity=None, guard: FoldGuard | None = None):
    """The flow's objective on the connectivity ``F`` with ``n`` vertices: a function
    ``x (3n,) -> (E, ∇E (3n,))`` of the flattened positions, the sum of

    * ``energy_weight`` · the developability energy ``energy_name`` (§7.2);
    * ``orientation = (R (m,3), cos_limit, weight)``: :func:`~.penalties.orientation_penalty`;
    * ``defect = (mask (n,), cutoff, weight, smoothing)``: :func:`~.penalties.defect_penalty`;
    * ``fidelity = (weight, anchor)``: :func:`~.fidelity.surface_pull` + :func:`~.fidelity.input_pull`
      against the correspondences of the :class:`~.fidelity.Anchor` (refreshed by the caller).

    With a ``guard`` (set to the current iterate by the caller), trial points it rejects get
    E = +∞ (and a zero gradient), which the line searches treat as "step too long".
    """
    topo = star_topology(F, n)

    def fun(x):
        if guard is not None and guard.N is not None and not guard.ok(x):
            return np.inf, np.zeros_like(x)
        X = x.reshape(n, 3)
        if energy_weight > 0:
            E, G = energy(energy_name, X, F, topo)
            f, G = energy_weight * float(E.sum()), energy_weight * G
        else:
            f, G = 0.0, np.zeros_like(X)
        terms = []
        if orientation is not None:
            terms.append(orientation_penalty(X, F, *orientation))
        if defect is not None:
            terms.append(defect_penalty(X, F, *defect))
        if fidelity is not None:
            terms += [surface_pull(X, F, *fidelity), input_pull(X, *fidelity)]
        for Et, Gt in terms:
            f += Et
            G = G + Gt
        return f, G.ravel()

    return fun


def converged(descents: list[float], f: float, rule: StopSettings, gnorm: float, n: int) -> bool:
    """Stop when |g|/√n < ``rule.gradient_tolerance``, or the optimiser's own descent over the last
    ``rule.window`` steps (``descents``: E before − E after, per step) is below
    ``rule.relative_decrease`` · E (``f``). Only the decrease achieved by the steps counts:
    remeshing changes the energy too (up or down) and would otherwise stop the round early or keep
    it running."""
    if gnorm / np.sqrt(n) < rule.gradient_tolerance:
        return True
    if len(descents) >= rule.window:
        return f <= 0 or sum(descents[-rule.window:]) < rule.relative_decrease * f
    return False


def _round_objective(rnd: RoundSettings, settings: FlowSettings, F, n, Rv, seam, anchor, guard):
    """:func:`objective` of one round, its penalties switched on by the settings; ``Rv (n,3)``: the
    reference normals, ``seam (n,) bool``: the vertices exempt from the defect penalty (or None)."""
    orientation = defect = fidelity = None
    if settings.orientation_weight > 0:
        cos_limit = float(np.cos(np.radians(settings.orientation_limit_deg)))
        orientation = (face_references(F, Rv), cos_limit, settings.orientation_weight)
    if rnd.defect_weight > 0:
        mask = interior_vertex_mask(F, n)
        if seam is not None:
            mask &= ~seam
        defect = (mask, rnd.defect_cutoff, rnd.defect_weight, rnd.defect_smoothing)
    if settings.fidelity > 0:
        fidelity = (settings.fidelity, anchor)
    return objective(F, n, rnd.energy, rnd.energy_weight, orientation=orientation, defect=defect,
                     fidelity=fidelity, guard=guard)


def _flow_round(r: int, rnd: RoundSettings, settings: FlowSettings, V, F, Rv, anchor, history, info, progress):
    """Round ``r`` of the schedule from ``(V, F)``: steps of the round's optimiser, each followed by
    a small-angle repair (which resets the optimiser's memory), until the stopping rule holds.
    Appends to ``history`` and ``info``; returns ``(V, F, Rv, stop reason)``."""
    seam = None
    if rnd.defect_weight > 0 and rnd.seam_energy > 0:
        seam = finish_seam_mask(V, F, rnd.energy, rnd.seam_energy, rnd.seam_defect, settings.seam_min_size,
                                settings.seam_thinning)
        info["seam_vertices"] = int(seam.sum())
    opt = make_optimizer(rnd.optimizer, **({"step": rnd.step} if rnd.optimizer == "fixed" else {}))

    def start(V, F, Rv, seam):
        """The objective, iterate, energy and gradient at (V, F), with the guard set there."""
        guard = FoldGuard(F, settings.max_face_turn_deg)
        fun = _round_objective(rnd, settings, F, len(V), Rv, seam, anchor, guard)
        x = V.ravel().copy()
        guard.set(x)
        if anchor is not None:
            anchor.refresh(V)
        return (guard, fun, x) + fun(x)

    guard, fun, x, f, g = start(V, F, Rv, seam)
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
        V, F, changed, (Rv, seam) = repair_carrying_fields(V, F, settings.min_angle_deg, Rv, seam)
        if changed:
            info["repairs"] += 1
            opt.reset(keep_scale=True)  # the variables were renumbered
            guard, fun, x, f, g = start(V, F, Rv, seam)
        else:
            guard.set(x)
            if anchor is not None and (it + 1) % settings.fidelity_refresh == 0:
                anchor.refresh(V)  # the objective moved: the next step starts afresh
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
    return x.reshape(-1, 3), F, Rv, reason


def _thinning_round(r: int, rnd: RoundSettings, settings: FlowSettings, V, F, Rv, anchor, history, info, progress):
    """Round ``r`` as Gauss image thinning (:func:`~pipeline.geometry.developable.thinning.thinning_step`),
    each step followed by the small-angle repair; stops like a flow round, on the decrease of the
    mean star λ over the window. Returns ``(V, F, Rv, stop reason)``."""
    if anchor is not None:
        anchor.refresh(V)
    descents: list[float] = []
    previous, reason = None, "max_iterations"
    radius = np.radians(rnd.thinning_radius_deg)
    for it in range(rnd.max_iterations):
        V, lam = thinning_step(V, F, None, radius, rnd.thinning_proximity, settings.fidelity, anchor, Rv)
        V, F, changed, (Rv,) = repair_carrying_fields(V, F, settings.min_angle_deg, Rv)
        if anchor is not None and (changed or (it + 1) % settings.fidelity_refresh == 0):
            anchor.refresh(V)
        info["steps"] += 1
        if previous is not None:
            descents.append(previous - lam)
        previous = lam
        history.append((r, it, lam, 0.0, len(F)))
        if progress is not None:
            progress.update()
            progress.set_postfix(round=r, thinning=f"{lam:.3g}", faces=len(F))
        if converged(descents, lam, rnd.stop, np.inf, len(V)):
            reason = "converged"
            break
    return V, F, Rv, reason


def _snap_finish(settings: FlowSettings, V, F, Rv, info, seam=None):
    """Snap the nearly flat vertices onto K = 0 (:func:`snap_flat`), repair, and snap again while
    the repair changed the mesh or (with fixed seams) a pass stopped short of K = 0 by its
    iteration cap; at most three passes. With ``snap_seam_energy`` the seams
    (:func:`finish_seam_mask` with the last round's energy) are fixed first and never snapped.
    ``seam``: a seam mask fixed earlier (the hinge finish's, carried through its repairs) instead.
    Accumulates the snap statistics in ``info``; returns ``(V, F, Rv)``."""
    free = seam
    if free is None and settings.snap_seam_energy > 0:
        free = finish_seam_mask(V, F, settings.rounds[-1].energy, settings.snap_seam_energy,
                                settings.snap_seam_defect, settings.seam_min_size, settings.seam_thinning)
        info["snap_seam_vertices"] = int(free.sum())
    # with fixed seams the full angle floor is kept; without, half of it (the repairs between
    # passes clean up)
    floor = settings.min_angle_deg if free is not None else 0.5 * settings.min_angle_deg
    passes, iterations_before = 0, 0
    for _ in range(3):
        V, stats = snap_flat(V, F, settings.snap_cutoff, settings.snap_iterations, floor,
                             references=face_references(F, Rv), max_move=settings.snap_max_move, free=free)
        for key in ("snap_iterations", "snap_dropped"):  # totals over the passes
            stats[key] = stats.get(key, 0) + info.get(key, 0)
        info.update(stats)
        passes += 1
        V, F, changed, (Rv, free) = repair_carrying_fields(V, F, settings.min_angle_deg, Rv, free)
        unfinished = free is not None and stats.get("snap_max_abs_K", 0.0) > 1e-9 \
            and stats["snap_iterations"] > iterations_before
        iterations_before = stats["snap_iterations"]
        if not changed and not unfinished:
            break
    info["snap_passes"] = passes
    return V, F, Rv


def _hinge_finish(settings: FlowSettings, V, F, Rv, anchor, info, progress):
    """The hinge finish (:func:`~pipeline.geometry.developable.hinge_finish.hinge_finish`) with the
    seams fixed as for the snap (:func:`finish_seam_mask` with the last round's energy), after the
    edge flips towards the rulings (:func:`~.ruling_flips.ruling_aligned_flips`) when
    ``hinge_ruling_flips``. A finish that leaves the mesh worse than it found it
    (:func:`finish_made_worse`) is undone: ``info['hinge_undone']`` 1 and ``hinge_undone_why``."""
    seam = finish_seam_mask(V, F, settings.rounds[-1].energy, settings.snap_seam_energy,
                            settings.snap_seam_defect, settings.seam_min_size, settings.seam_thinning)
    info["snap_seam_vertices"] = int(seam.sum())
    before = (V.copy(), F.copy(), Rv.copy(), seam.copy())
    if settings.hinge_ruling_flips:
        F, info["hinge_ruling_flips"] = ruling_aligned_flips(V, F, seam, settings.min_angle_deg)
    V, F, seam, Rv, stats = hinge_finish(V, F, seam, settings, anchor=anchor, Rv=Rv, progress=progress)
    info.update(stats)
    worse = finish_made_worse(before[0], before[1], before[2], V, F, Rv)
    info["hinge_undone"] = int(worse is not None)
    if worse is not None:
        info["hinge_undone_why"] = worse
        V, F, Rv, seam = before
    return V, F, Rv, seam


# a finished face turned inside out this close (in mean edge lengths) to one of the finish's input
# belongs to the same fold (:func:`finish_made_worse`)
INVERTED_NEAR = 3.0


def inverted_faces(V: np.ndarray, F: np.ndarray, Rv: np.ndarray) -> np.ndarray:
    """Indices of the faces whose unit normal points against their reference normal
    (:func:`face_references` of the carried vertex normals ``Rv``): turned inside out by the flow."""
    return np.flatnonzero(np.einsum("ij,ij->i", face_normals(V, F), face_references(F, Rv)) < 0)


def finish_made_worse(V0, F0, R0, V1, F1, R1) -> str | None:
    """Why the finished mesh ``(V1, F1)`` (reference normals ``R1``) is worse than the finish's input
    ``(V0, F0, R0)``, or None: a lower hinge-DAF (:func:`hinge_daf`: the finish exists to raise it) or
    an inverted face (:func:`inverted_faces`) away from those of its input: a finished inverted face
    within INVERTED_NEAR mean edge lengths of an inverted input face belongs to the same fold (a
    thin flap the flow could not open; the finish may move it around). On a surface the flow
    could not develop (its curvature at isolated vertices, too few seams to hold it) the finish
    crumples every star."""
    h0, h1 = hinge_daf(V0, F0), hinge_daf(V1, F1)
    if h1 < h0:
        return f"hinge-DAF {h0:.3f} -> {h1:.3f}"
    b0, b1 = inverted_faces(V0, F0, R0), inverted_faces(V1, F1, R1)
    if len(b1) and len(b0):
        reach = INVERTED_NEAR * float(corner_edge_lengths(V1, F1).mean())
        far = cKDTree(V0[F0[b0]].mean(axis=1)).query(V1[F1[b1]].mean(axis=1))[0] > reach
    else:
        far = np.ones(len(b1), dtype=bool)
    if far.any():
        return f"inverted faces {len(b0)} -> {len(b1)}"
    return None


def flow(V: np.ndarray, F: np.ndarray, settings: FlowSettings, progress=None):
    """Run the schedule ``settings.rounds`` on ``(V (n,3), F (m,3))``, already scaled to unit
    bounding-box diagonal (the energies are scale-invariant, so steps and tolerances mean the same
    on every mesh), then the finish ``settings.finish``: "snap" snaps the nearly flat vertices
    onto K = 0 (when ``snap_cutoff > 0``); "hinge" runs the hinge finish first (when
    ``hinge_iterations > 0``) and then that snap, which then only has the last few 1e-3 of K to
    remove (a small ``snap_cutoff`` keeps it to the vertices the finish made nearly flat).

    The orientation penalty's reference normals start as the input's vertex normals and are carried
    along: interpolated by subdivision, inherited from the nearest old vertex by a repair.
    ``progress``: an optional bar (``update()``, ``set_postfix(...)``) advanced once per step.

    Returns ``(V', F', history (h,5), info)``: history rows (round, iteration, energy, |g|/√n,
    faces) per step; info has ``steps``, ``evaluations``, ``repairs``, ``stop`` (per-round stop
    reason: "converged", "no_descent" or "max_iterations"), the snap statistics (``snap_*``),
    ``seam_vertices``, the meshes ``flow`` (after the last pure-energy round) and ``polished``
    (after the polishing rounds or the hinge finish, before the snap) as (V, F), ``face_references
    (m',3)`` of the result and ``held (n,) bool``: the input vertices whose fidelity band is smaller
    than ``fidelity_tolerance`` (:func:`~.fidelity.input_tolerances`; none without fidelity).

    BLAS runs single-threaded meanwhile: the flow's BLAS calls are vector dot products (the
    L-BFGS recursion, the snap's residuals), which OpenBLAS splits over threads for long vectors
    (the flow at 24k faces, not at 6k); on a loaded machine such a call can wait ~2 ms for its
    threads (a 12k-entry dot: 1.4 µs on one thread).
    """
    with threadpool_limits(limits=1, user_api="blas"):
        return _flow(V, F, settings, progress)


def _flow(V: np.ndarray, F: np.ndarray, settings: FlowSettings, progress=None):
    """:func:`flow` without the BLAS thread limit."""
    anchor = (Anchor(MeshDistance(V, F), settings.fidelity_tolerance, V, F, settings.fidelity_keep_developable)
              if settings.fidelity > 0 else None)
    Rv = vertex_normals(V, F)
    history: list[tuple] = []
    info = {"steps": 0, "evaluations": 0, "repairs": 0, "stop": [],
            "held": np.zeros(len(V), dtype=bool) if anchor is None else anchor.input_tolerance < settings.fidelity_tolerance}
    schedule = [(rnd, rnd.subdivide_before) for rnd in settings.rounds]
    r = 0
    while r < len(schedule):
        rnd, subdivide = schedule[r]
        if subdivide:
            V, F, fields = midpoint_subdivide(V, F, {"R": Rv})
            Rv = fields["R"] / np.maximum(np.linalg.norm(fields["R"], axis=1, keepdims=True), 1e-300)
        run_round = _thinning_round if rnd.method == "thinning" else _flow_round
        V, F, Rv, reason = run_round(r, rnd, settings, V, F, Rv, anchor, history, info, progress)
        info["stop"].append(reason)
        if rnd.method == "flow" and rnd.defect_weight == 0 and rnd.energy_weight > 0:
            # the paper's flow alone: measured before any polishing round or snap changes it
            info["flow"] = (V.copy(), F.copy())
        if settings.auto_subdivide and reason != "max_iterations" and 4 * len(F) <= settings.max_faces \
                and r == len(schedule) - 1:
            schedule.append((rnd, True))
        r += 1
    V, F, _, (Rv,) = repair_carrying_fields(V, F, settings.min_angle_deg, Rv)
    seam = None
    if settings.finish == "hinge" and settings.hinge_iterations > 0:
        V, F, Rv, seam = _hinge_finish(settings, V, F, Rv, anchor, info, progress)
    info["polished"] = (V.copy(), F.copy())   # after the polishing rounds or the hinge finish
    if settings.finish != "none" and settings.snap_cutoff > 0 and settings.snap_iterations > 0:
        V, F, Rv = _snap_finish(settings, V, F, Rv, info, seam)  # the hinge finish's seams, carried
    info["face_references"] = face_references(F, Rv)
    return V, F, np.asarray(history, dtype=np.float64).reshape(-1, 5), info
