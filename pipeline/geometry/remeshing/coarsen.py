"""Coarsening to a clean, well-shaped coarse mesh: the geometry of the coarsen stage.

Quadric decimation to the target (:mod:`.decimation`), isotropic remeshing projected onto the
input (:mod:`.isotropic`) with a few error-driven passes that refine the sizing field where the
coarse surface is too far from the input, sliver clean-up (:mod:`.slivers`), and a check that
genus, boundary loops and components are those of the input. An input of more than
``WORKING_FACES`` faces (a scan of millions) is first decimated to that working size, which then
stands for the input.
"""

from __future__ import annotations

import math

import numpy as np

from scipy.spatial import cKDTree

from pipeline.geometry.core.distance import MeshDistance
from pipeline.geometry.core.quantities import face_areas
from pipeline.geometry.core.report import mesh_report
from pipeline.geometry.core.topology import topology_signature
from pipeline.geometry.remeshing.decimation import decimate_quadric, decimate_to_working_size
from pipeline.geometry.remeshing.edits import drop_unreferenced, edge_topology
from pipeline.geometry.remeshing.isotropic import SizingField, edge_length_for_face_count, isotropic_remesh
from pipeline.geometry.remeshing.relaxation import ReferenceSurface, boundary_corners
from pipeline.geometry.remeshing.slivers import clean_slivers

__all__ = ["coarsen_mesh", "hausdorff_to_dense", "longest_edge", "WORKING_FACES"]

# inputs with more faces are decimated to this many before the verified decimation and remeshing
WORKING_FACES = 100_000
# from a working-size mesh the library decimates to this many times the target only, and the
# remesher's collapses (which keep angles) take it the rest of the way (docs/decisions.md)
WORKING_DECIMATION_FACTOR = 3


def coarsen_mesh(V, F, target_faces=None, target_edge_length=None, iterations: int = 8, rng_seed: int = 0,
                 error_tolerance: float = 0.006, refine_passes: int = 3, sliver_angle: float = 21.0,
                 working_faces: int = WORKING_FACES, signature=None, progress=None, refine_below_target: bool = False):
    """Coarsen a triangle mesh to about ``target_faces`` faces (or edge length ``target_edge_length``).

    1. quadric decimation to the target (:func:`decimate_quadric`: verified, boundary-safe);
    2. isotropic remeshing (:func:`isotropic_remesh`) at ``L = sqrt(4A / (√3 N))`` (A = area,
       N = target faces: an equilateral mesh with edge L has ``≈ 4A / (√3 L²)`` faces), projected
       onto the input surface; collapses/flips never move the surface by more than
       ``max(error_tolerance · diag, 0.2 L)``;
    3. up to ``refine_passes`` error-driven passes: where input vertices are farther than
       ``error_tolerance · diag`` (bounding-box diagonal) from the result, the sizing field is
       refined (:class:`SizingField`) and globally rescaled so that the predicted face count stays
       on target; refinement stops when it would coarsen the rest by more than 30 %. Then up to
       three rescaling passes bring the face count within 5 % of the target (the count has priority
       over the error goal). Of the results within 5 % of the target count, the one with the
       smallest error is kept (the passes are not monotone);
    4. sliver clean-up (:func:`clean_slivers`, angles below ``sliver_angle`` = 21° by default,
       a margin over the 20° quality goal).

    0. an input of more than twice ``max(working_faces, 20 × target)`` faces is first decimated to
       that working size (:func:`decimate_to_working_size`: fast_simplification, border kept,
       topology and orientation checked), and the result stands for the input in every step below
       (``info["working_faces"]``; its area sets ``L``); step 1 then decimates to
       ``WORKING_DECIMATION_FACTOR`` (3) × the target only (when remeshing follows) and removes the
       pockets the library leaves on noisy meshes. If no working size passes the checks, the input
       is used as it is.

    ``target_edge_length`` (if given) overrides ``target_faces``; ``iterations=0`` means decimation
    and clean-up only. ``signature``: the input's :func:`topology_signature`, if the caller knows it
    (an input read by :func:`pipeline.io.read_mesh` carries it in its report). ``progress(what)``, if
    given, is called as each step begins. A mesh that already has ``<= target_faces`` faces is only cleaned of
    degenerate slivers (angles below 1°, by flips/collapses) and is otherwise returned unchanged,
    unless ``refine_below_target`` (and ``iterations > 0``): a mesh with fewer faces than the target
    then skips step 1 and is remeshed up to the target by steps 2–4 (a low-poly input, its long thin
    triangles made isotropic at the target resolution, on its own surface).
    Deterministic: no randomness is used (``rng_seed`` is only recorded, for interface stability),
    all tie-breaks are by index, so the same input gives byte-identical output. The result has the
    same boundary loop count, component count and genus as the input and is manifold and
    consistently oriented; this is verified and a ``RuntimeError`` is raised otherwise.
    Returns ``(V, F, info)`` with the method used, the final edge length and a quality report.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    step = progress if progress is not None else (lambda what: None)
    step("checking the input")
    sig_in = topology_signature(F, len(V)) if signature is None else tuple(signature)
    if not sig_in[0]:
        raise ValueError("coarsen_mesh needs a manifold input mesh")
    if target_faces is None and target_edge_length is None:
        raise ValueError("give target_faces or target_edge_length")
    if target_edge_length is not None:  # an edge length overrides a face count
        area = float(face_areas(V, F).sum())
        target_faces = max(4, int(round(4.0 * area / (math.sqrt(3.0) * float(target_edge_length) ** 2))))
    faces_in, goal, working = len(F), max(working_faces, 20 * target_faces), None
    if len(F) > 2 * goal:
        step(f"decimating {len(F):,} faces to a working size")
        working = decimate_to_working_size(V, F, goal, sig_in)
        if working is not None:
            V, F = working
    if target_edge_length is not None:
        L = float(target_edge_length)
    else:  # the area of what stands for the input (a dense scan's noise adds area the surface has not)
        L = edge_length_for_face_count(float(face_areas(V, F).sum()), target_faces)
    info = {"faces_in": int(faces_in), "target_faces": int(target_faces), "target_edge_length": L,
            "rng_seed": int(rng_seed)}
    if working is not None:
        info["working_faces"] = int(len(F))
    refine = refine_below_target and iterations > 0 and len(F) < target_faces
    if len(F) <= target_faces and not refine:
        Vc, Fc = clean_slivers(V, F, min_angle_deg=1.0, rounds=2)
        Vc, Fc, _ = drop_unreferenced(Vc, Fc)
        info.update(method="clean_only")
    else:
        if refine:      # fewer faces than the target: the remesher's splits refine it
            Vd, Fd, method = V, F, "none"
        else:
            step("decimating")
            factor = WORKING_DECIMATION_FACTOR if working is not None and iterations > 0 else 1
            Vd, Fd, method = decimate_quadric(V, F, factor * target_faces, return_method=True,
                                              without_pockets=working is not None)
        info["decimation"] = method
        corners = V[boundary_corners(V, F, L, 50.0)]
        ref = ReferenceSurface(V, F)
        size = SizingField(L)
        diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
        tol = error_tolerance * diag
        # bound on the surface change of one collapse/flip: the error goal, but never so tight that
        # the target face count cannot be reached (chord errors grow with L)
        op_tol = max(tol, 0.2 * L)
        step("remeshing")
        Vc, Fc = isotropic_remesh(Vd, Fd, size, iterations=iterations, reference=ref, corners=corners,
                                  max_error=op_tol)
        # error-driven adaptation: refine the sizing field where input vertices are farther than
        # `tol` from the coarse surface, rescale it so that the predicted face count stays on the
        # target, remesh a few more iterations (a fixed, small number of passes)
        ref_c = V[F].mean(axis=1)
        ref_a = face_areas(V, F)

        def predicted(sz):
            return float(np.sum(ref_a * 4.0 / (math.sqrt(3.0) * sz(ref_c) ** 2)))

        passes = 0
        if iterations <= 0:
            refine_passes = 0  # no remeshing requested: decimation + clean-up only
        errs = []
        best = []  # (max error, pass, V, F) of the results whose face count is within 5 %

        def measure(Vx, Fx):
            """Error of the input vertices against the result, and of the result's boundary-edge
            midpoints against the input (a boundary chord cuts across a curved hole)."""
            _, d_, fi_ = MeshDistance(Vx, Fx).query(V)
            Tx = edge_topology(Fx, len(Vx))
            B = Tx.E[Tx.bedge]
            mids = 0.5 * (Vx[B[:, 0]] + Vx[B[:, 1]])
            dm_ = ref.surf.query(mids)[1] if len(B) else np.zeros(0)
            e = max(float(d_.max()), float(dm_.max(initial=0.0)))
            errs.append(e / diag)
            if abs(len(Fx) / target_faces - 1.0) <= 0.05:
                best.append((e, len(best), Vx, Fx))
            return d_, fi_, mids, dm_

        for _ in range(refine_passes):
            d, fi, mids, dm = measure(Vc, Fc)
            hot = np.flatnonzero(d > tol)
            hot_m = np.flatnonzero(dm > tol)
            ratio = len(Fc) / target_faces
            if len(hot) == 0 and len(hot_m) == 0 and abs(ratio - 1.0) <= 0.05:
                break
            calib = len(Fc) / predicted(size)
            if len(hot) or len(hot_m):
                # worst input vertex per coarse face, and the bad boundary chords' midpoints
                o = hot[np.lexsort((hot, -d[hot], fi[hot]))]
                first = np.ones(len(o), dtype=bool)
                first[1:] = fi[o][1:] != fi[o][:-1]
                o = o[first]
                pts = np.concatenate([V[o], mids[hot_m]])
                err = np.concatenate([d[o], dm[hot_m]])
                hs = np.maximum(size(pts) * np.clip(np.sqrt(0.5 * tol / err), 0.25, 0.7), 0.3 * L)
                trial = size.refined(pts, hs)
                trial = trial.scaled(math.sqrt(calib * predicted(trial) / target_faces))
                if trial.L > 1.3 * L:
                    # the error goal is out of reach at this face count: refining further would
                    # coarsen the rest of the mesh too much; keep the current field
                    break
                size = trial
            else:
                size = size.scaled(math.sqrt(calib * predicted(size) / target_faces))
            step(f"refining where the error is large (pass {passes + 1})")
            Vc, Fc = isotropic_remesh(Vc, Fc, size, iterations=max(2, iterations // 2), reference=ref,
                                      corners=corners, max_error=op_tol)
            passes += 1
        # the face count has priority over the error goal: rescale until within 5 % (a couple of
        # short passes at most)
        for _ in range(3 if iterations > 0 else 0):
            ratio = len(Fc) / target_faces
            if abs(ratio - 1.0) <= 0.05:
                break
            size = size.scaled(math.sqrt(ratio))
            step("rescaling to the face count")
            Vc, Fc = isotropic_remesh(Vc, Fc, size, iterations=max(2, iterations // 3), reference=ref,
                                      corners=corners, max_error=op_tol)
            passes += 1
        if passes > len(errs) - 1 or not errs:  # the last remeshed result is not measured yet
            measure(Vc, Fc)
        if best:
            # refinement passes are not monotone: keep the most accurate result on target
            best.sort(key=lambda t: (t[0], t[1]))
            Vc, Fc = best[0][2], best[0][3]
        info["refine_passes"] = passes
        info["error_per_pass"] = ",".join(f"{e:.4f}" for e in errs)
        info["remesh_edge_length"] = size.L
        info["refined_spots"] = int(len(size.points))
        step("cleaning slivers")
        Vc, Fc = clean_slivers(Vc, Fc, min_angle_deg=sliver_angle, max_length=2.0 * size.L, max_error=op_tol,
                               reference=ref)
        info.update(method="refine+remesh" if refine else "decimate+remesh")
    sig_out = topology_signature(Fc, len(Vc))
    if sig_out != sig_in:
        raise RuntimeError(f"coarsening changed the topology: {sig_in} -> {sig_out}")
    rep = mesh_report(Vc, Fc)
    info.update(faces=rep["n_faces"], vertices=rep["n_vertices"] - rep["n_unreferenced_vertices"],
                boundary_loops=rep["boundary_loops"], components=rep["components"],
                genus=sum(c["genus"] for c in rep["per_component"]), min_angle_deg=rep["angles"]["min"],
                share_30_90=rep["angles"]["share_30_90"])
    return Vc, Fc, info


def hausdorff_to_dense(V, F, Vc, Fc, stride: int = 16) -> float:
    """``hausdorff_distance(V, F, Vc, Fc)`` (the vertex-sampled symmetric Hausdorff distance
    ``max(max_a d(a, Sc), max_b d(b, S))`` over the referenced vertices, exact point-to-surface
    parts) for a dense mesh ``(V, F)`` of millions of faces and a coarse one ``(Vc, Fc)``: the same
    number, without a distance search structure on the dense faces.

    * dense vertices ``a`` to the coarse surface ``Sc``: only the maximum matters. ``d(., Sc)`` is
      1-Lipschitz, so with exact distances at every ``stride``-th dense vertex ``q``,
      ``d(a, Sc) <= d(q, Sc) + |a - q|`` (``q`` the nearest of them) bounds the rest; exact
      distances are computed from the largest bound down, in growing batches, until no bound left
      exceeds the largest distance found;
    * coarse vertices ``b`` to the dense surface ``S``: the closest point lies on a face with a
      vertex within ``r_b`` = (distance to the nearest dense vertex + longest dense edge) of ``b``, so
      the exact search runs on the faces touching the dense vertices in those balls.

    Inputs: ``V (n,3)``, ``F (m,3)``, ``Vc (nc,3)``, ``Fc (mc,3)``. Output: the distance (float).
    Each distance is computed as :class:`MeshDistance` computes it, so the maximum is the same.
    """
    V, Vc = np.asarray(V, dtype=np.float64), np.asarray(Vc, dtype=np.float64)
    F, Fc = np.asarray(F, dtype=np.int64), np.asarray(Fc, dtype=np.int64)
    used = np.flatnonzero(np.bincount(F.ravel(), minlength=len(V)))
    P = V[used]
    Pc = Vc[np.flatnonzero(np.bincount(Fc.ravel(), minlength=len(Vc)))]
    coarse = MeshDistance(Vc, Fc)
    seeds = np.arange(0, len(P), max(1, int(stride)))
    d_seed = coarse.query(P[seeds])[1]
    gap, near_seed = cKDTree(P[seeds], balanced_tree=False, compact_nodes=False).query(P)
    bound = (d_seed[near_seed] + gap) * (1 + 1e-12)  # the margin covers the rounding of the sum
    bound[seeds] = -np.inf  # already exact
    far = float(d_seed.max())
    open_ = np.flatnonzero(bound > far)
    order = open_[np.argsort(-bound[open_], kind="stable")]
    start, batch = 0, 4096
    while start < len(order) and bound[order[start]] > far:
        far = max(far, float(coarse.query(P[order[start:start + batch]])[1].max()))
        start += batch
        batch *= 2
    dense_tree = cKDTree(P, balanced_tree=False, compact_nodes=False)  # faster to build, same answers
    up = dense_tree.query(Pc)[0]
    longest = longest_edge(V, F)
    balls = dense_tree.query_ball_point(Pc, up + longest * (1 + 1e-9), return_sorted=False)
    mark = np.zeros(len(V), dtype=bool)
    mark[used[np.concatenate([np.asarray(x, dtype=np.int64) for x in balls])]] = True
    nearby = F[mark[F].any(axis=1)]
    back = float(MeshDistance(V, nearby).query(Pc)[1].max(initial=0.0))
    return max(far, back)


def longest_edge(V, F, block: int = 1 << 18) -> float:
    """``max_f max_i |x_{F[f,i+1]} - x_{F[f,i]}|``, the longest edge of the mesh, ``block`` faces
    at a time (a Python loop over ~17 blocks for 4M faces, so that the temporaries stay ~20 MB)."""
    V, F = np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)
    best = 0.0
    for start in range(0, len(F), block):
        P = V[F[start:start + block]]
        E = P[:, [1, 2, 0]] - P
        best = max(best, float(np.einsum("ijk,ijk->ij", E, E).max(initial=0.0)))
    return math.sqrt(best)
